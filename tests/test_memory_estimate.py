"""The fake-tensor memory estimator: the tracker's arithmetic, and a tiny training step's parts."""

from pathlib import Path

import pytest
import torch
from torch._subclasses.fake_tensor import FakeTensorMode

from ppmstereo.config import load_config
from ppmstereo.networks import build_model
from ppmstereo.training.memory_estimate import (
    BLOCK,
    MIB,
    StorageTracker,
    estimate_inference_window,
    estimate_training_step,
)

CONFIG = str(Path(__file__).resolve().parents[1] / "configs" / "train" / "synthetic.yaml")
TINY = ["model.train_iters=2", "model.test_iters=1"]  # 2: every parameter gets a gradient


def test_tracker_counts_new_storages_frees_and_keeps_the_peak():
    with FakeTensorMode():
        tracker = StorageTracker()
        with tracker:
            x = torch.empty(1000)  # 4000 B -> one 4096 B block
            y = x * 2  # a second storage
            view = y[:10]  # a view: no new storage
            assert tracker.live["activations"] == 2 * 4096
            del y, view
            tracker.phase = "temporaries"
            z = torch.empty(10)  # 40 B -> 512 B
            assert tracker.live == {**tracker.live, "activations": 4096, "temporaries": BLOCK}
            tracker.adopt([x], "parameters")  # re-tagging moves bytes, does not add them
            assert tracker.live["activations"] == 0 and tracker.live["parameters"] == 4096
            del z
        assert tracker.peak == 2 * 4096  # 4096 + 4096 beat 4096 + 512
        assert tracker.peak_live["activations"] == 2 * 4096


def test_fake_estimate_equals_the_tracker_on_real_tensors():
    """Fake tensors carry the real shapes and dtypes, so the traced peak is the real one."""
    cfg = load_config(CONFIG, TINY)
    fake = estimate_inference_window(cfg, 32, 64, 2)
    torch.manual_seed(0)
    model = build_model(cfg.model).eval()
    left = torch.rand(1, 2, 3, 32, 64) * 255
    tracker = StorageTracker()
    tracker.adopt([*model.parameters(), *model.buffers()], "parameters")
    with tracker, torch.no_grad():
        model(left, left.roll(-2, dims=-1), iters=1)
    real = tracker.estimate()
    assert fake.peak_mib == pytest.approx(real.peak_mib, rel=1e-6)
    assert fake.activations_mib > 0


@pytest.fixture(scope="module")
def fp32_step():
    """The tiny model's step at 64 x 128 (the trace's cost is per op, not per pixel), fp32, batch 1."""
    cfg = load_config(CONFIG, TINY)
    return cfg, estimate_training_step(cfg, 64, 128, 2, batch=1, amp="none", ddp=True)


def test_training_step_parts_are_what_adamw_and_ddp_hold(fp32_step):
    cfg, one = fp32_step  # activations dominate: the peak is in backward
    two = estimate_training_step(cfg, 64, 128, 2, batch=2, amp="none", ddp=False)
    model = build_model(cfg.model)
    blocks = lambda ts: sum(-(-t.numel() * t.element_size() // BLOCK) * BLOCK for t in ts) / MIB  # noqa: E731
    trainable = [p for p in model.parameters() if p.requires_grad]
    assert one.parameters_mib == pytest.approx(blocks([*model.parameters(), *model.buffers()]))
    # AdamW: exp_avg and exp_avg_sq per parameter, plus a 0-dim step counter each.
    assert one.optimizer_mib == pytest.approx(2 * blocks(trainable) + len(trainable) * BLOCK / MIB)
    assert one.ddp_buckets_mib == pytest.approx(sum(p.numel() * 4 for p in trainable) / MIB)
    assert two.ddp_buckets_mib == 0
    assert 1.6 < two.activations_mib / one.activations_mib < 2.2  # activations scale with the batch
    assert one.total_mib == pytest.approx(one.peak_mib + one.ddp_buckets_mib)
    parts = one.parameters_mib + one.gradients_mib + one.optimizer_mib + one.activations_mib + one.temporaries_mib
    assert one.peak_mib == pytest.approx(parts)


def test_bf16_keeps_fewer_activation_bytes_than_fp32(fp32_step):
    cfg, fp32 = fp32_step
    bf16 = estimate_training_step(cfg, 64, 128, 2, amp="bf16", ddp=False)
    assert bf16.activations_mib < 0.9 * fp32.activations_mib
