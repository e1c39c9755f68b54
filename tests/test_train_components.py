"""Training pieces on their own: sampler, schedule, scaler, colour maps, replica digest."""

import numpy as np
import pytest
import torch
from torch import nn

from ppmstereo.training.distributed import ResumableShardSampler, parameter_digest
from ppmstereo.training.logging import colorize, visual_summary
from ppmstereo.errors import UserError
from ppmstereo.runtime import autocast_dtype
from ppmstereo.training.optim import (
    build_grad_scaler,
    build_optimizer,
    build_scheduler,
)


def test_sampler_is_a_function_of_seed_and_epoch():
    a, b = ResumableShardSampler(10, seed=3), ResumableShardSampler(10, seed=3)
    a.set_epoch(2), b.set_epoch(2)
    assert list(a) == list(b) and sorted(a) == list(range(10))
    b.set_epoch(3)
    assert list(a) != list(b)


def test_sampler_skips_to_position():
    s = ResumableShardSampler(9, seed=0)
    s.set_epoch(1)
    full = list(s)
    s.set_epoch(1, start=4)
    assert list(s) == full[4:] and len(s) == 5


def test_sampler_shards_cover_the_epoch_once():
    shards = [ResumableShardSampler(10, rank=r, world_size=3, seed=1) for r in range(3)]
    for s in shards:
        s.set_epoch(0)
    indices = [i for s in shards for i in s]
    assert len(indices) == 12  # padded to a multiple of the world size, like DistributedSampler
    assert set(indices) == set(range(10))
    assert len({len(list(s)) for s in shards}) == 1


def test_optimizer_and_one_cycle_schedule():
    model = nn.Linear(2, 2)
    model.bias.requires_grad_(False)
    opt = build_optimizer(model, lr=3e-4, weight_decay=1e-5, eps=1e-8)
    assert len(opt.param_groups[0]["params"]) == 1  # frozen parameters are left out
    group = opt.param_groups[0]
    assert group["weight_decay"] == 1e-5 and group["eps"] == 1e-8
    sched = build_scheduler(opt, max_lr=3e-4, total_steps=100, pct_start=0.1)
    lrs = []
    for _ in range(100):
        lrs.append(opt.param_groups[0]["lr"])
        opt.step()
        sched.step()  # stepping after the last step must not raise
    assert max(lrs) == pytest.approx(3e-4, rel=0.05)
    assert lrs[0] < lrs[10] and lrs[-1] < lrs[50] and min(lrs) > 0


def test_amp_settings():
    assert autocast_dtype("none") is None and autocast_dtype("bf16") is torch.bfloat16
    with pytest.raises(UserError, match="train.amp"):
        autocast_dtype("fp8", option="train.amp")
    assert build_grad_scaler("bf16", torch.device("cpu")) is None
    assert build_grad_scaler("fp16", torch.device("cpu")) is not None


def test_colorize_and_visual_summary():
    img = colorize(torch.linspace(0, 1, 12).reshape(3, 4), 0.0, 1.0)
    assert img.shape == (3, 3, 4) and img.dtype == np.uint8
    assert not np.array_equal(img[:, 0, 0], img[:, -1, -1])
    with pytest.raises(ValueError, match=r"\(H, W\)"):
        colorize(torch.zeros(2, 3, 4), 0, 1)
    images = visual_summary(
        torch.rand(3, 8, 8) * 255, torch.rand(1, 8, 8) * 9, torch.rand(1, 8, 8) * 9,
        torch.rand(1, 8, 8),
    )
    assert set(images) == {"left", "ground_truth", "prediction", "confidence"}
    assert all(v.dtype == np.uint8 and v.shape == (3, 8, 8) for v in images.values())


def test_parameter_digest_sees_one_bit():
    model = nn.Linear(3, 3)
    before = parameter_digest(model)
    with torch.no_grad():
        model.weight[0, 0] = torch.nextafter(model.weight[0, 0], torch.tensor(9.0))
    assert parameter_digest(model) != before


def test_train_configs_load():
    from pathlib import Path

    from ppmstereo.config import load_config

    root = Path(__file__).resolve().parents[1] / "configs" / "train"
    cfgs = {p.stem: load_config(str(p)) for p in sorted(root.glob("*.yaml"))}
    assert {"synthetic", "sceneflow", "dr_sceneflow"} <= set(cfgs)
    for name in ("sceneflow", "dr_sceneflow"):
        cfg = cfgs[name]
        assert cfg.train.steps == 180000 and cfg.train.lr == pytest.approx(3e-4)
        assert cfg.train.amp == "bf16" and list(cfg.data.augment.crop_size) == [320, 512]
        assert all(spec.sample_len == 5 for spec in cfg.data.train)
    assert cfgs["synthetic"].data.train[0].name == "synthetic"


class _ThreadsOfCv2(torch.utils.data.Dataset):
    def __len__(self):
        return 2

    def __getitem__(self, i):
        import cv2

        return torch.tensor(cv2.getNumThreads())


def test_loader_workers_run_opencv_on_one_thread():
    from ppmstereo.data.workers import init_loader_worker

    loader = torch.utils.data.DataLoader(_ThreadsOfCv2(), num_workers=1, worker_init_fn=init_loader_worker)
    assert [int(x) for x in loader] == [1, 1]


def test_conv3d_through_2d_on_cpu_only_and_equal_either_way(monkeypatch):
    import torch.nn.functional as F

    from ppmstereo.update.conv3d import conv3d

    g = torch.Generator().manual_seed(0)
    x = torch.randn(2, 4, 5, 6, 7, generator=g)
    for kernel in [(1, 1, 5), (3, 1, 1), (1, 3, 1), (3, 3, 3)]:
        w = torch.randn(6, 4, *kernel, generator=g)
        b = torch.randn(6, generator=g)
        pad = tuple(k // 2 for k in kernel)
        torch.testing.assert_close(conv3d(x, w, b, pad, via_2d=True), conv3d(x, w, b, pad, via_2d=False),
                                   rtol=1e-5, atol=1e-5)
    calls = []
    real = F.conv3d
    monkeypatch.setattr(F, "conv3d", lambda *a, **k: calls.append(a[0].device.type) or real(*a, **k))
    conv3d(x, w, b, (1, 1, 1))  # CPU: the 2-D route, no F.conv3d
    assert calls == []
    conv3d(x.to("meta"), w.to("meta"), b.to("meta"), (1, 1, 1))  # any other device: F.conv3d (cuDNN on GPU)
    assert calls == ["meta"]


def test_cpu_only_settings_know_the_device():
    from ppmstereo.runtime import computes_on_cpu

    assert computes_on_cpu("cpu") and not computes_on_cpu("cuda") and not computes_on_cpu("cuda:1")
    assert computes_on_cpu("auto") == (not torch.cuda.is_available())


def test_the_torch_floor_covers_the_apis_we_call():
    """pyproject's torch floor is at least the newest API minimum of the package: torch.amp.GradScaler
    with a device argument (2.3), SDPA's ``scale=`` (2.1), FlopCounterMode (2.1)."""
    import re
    from pathlib import Path

    text = (Path(__file__).resolve().parents[1] / "pyproject.toml").read_text()
    floor = tuple(int(x) for x in re.search(r'"torch>=(\d+)\.(\d+)', text).groups())
    assert floor >= (2, 3)
    assert torch.amp.GradScaler("cpu") is not None
