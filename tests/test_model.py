"""The assembled PPMStereo: shapes, modes, memory states, errors, gradients, presets, golden."""

import zlib
from pathlib import Path

import pytest
import torch

from ppmstereo.config import load_config
from ppmstereo.losses import build_loss
from ppmstereo.model import SCALE_NAMES, PPMStereo, PPMStereoOutput
from ppmstereo.networks import build_model

CONFIGS = Path(__file__).resolve().parents[1] / "configs" / "model"
TINY = str(CONFIGS / "ppmstereo_tiny.yaml")


def _model(*overrides: str) -> PPMStereo:
    torch.manual_seed(0)
    return build_model(load_config(TINY, overrides).model)


def _clip(t: int, h: int = 64, w: int = 96, seed: int = 0):
    g = torch.Generator().manual_seed(seed)
    left = torch.rand(1, t, 3, h, w, generator=g) * 255
    return left, torch.roll(left, shifts=-3, dims=-1)  # right view: a 3 px shift


@pytest.mark.parametrize("t,k", [(1, 5), (3, 2), (6, 4)])
def test_training_outputs(t, k):
    model = _model(f"model.memory.k={k}").train()
    left, right = _clip(t)
    out = model(left, right, iters=2)
    assert isinstance(out, PPMStereoOutput)
    n_pred = 1 + 1 + 2  # N/2 at 1/16, N/2 at 1/8, N at 1/4
    assert len(out.predictions) == n_pred and len(out.confidences) == n_pred
    for p, u in zip(out.predictions, out.confidences):
        assert p.shape == (1, t, 1, 64, 96) and u.shape == (1, t, 1, 64, 96)
        assert torch.isfinite(p).all() and (u > 0).all() and (u < 1).all()
    assert torch.equal(out.disparity, out.predictions[-1])
    assert len(out.memory_states) == 3


def test_eval_outputs_trace_and_carried_states():
    model = _model("model.memory.k=2").eval()
    left, right = _clip(3)
    with torch.no_grad():
        out = model(left, right, iters=2, return_trace=True)
        assert out.disparity.shape == (1, 3, 1, 64, 96) and out.predictions == []
        assert list(out.trace) == list(SCALE_NAMES)
        assert [len(out.trace[s]) for s in SCALE_NAMES] == [1, 1, 2]  # one entry per iteration
        assert all(x.shape == (1, 3, 2) for v in out.trace.values() for x in v)
        assert [s.iteration for s in out.memory_states] == [1, 1, 2]
        again = model(left, right, iters=2, memory_states=out.memory_states, return_trace=True)
        assert [s.iteration for s in again.memory_states] == [2, 2, 4]
        assert [len(again.trace[s]) for s in SCALE_NAMES] == [1, 1, 2]  # only this call's picks
        assert model(left, right).disparity.shape == (1, 3, 1, 64, 96)  # test_iters default
    assert model.test_iters == 3 and model.train_iters == 3


def test_input_errors():
    model = _model().eval()
    left, right = _clip(2)
    with pytest.raises(ValueError, match="divisible by 32"):
        model(left[..., :48, :], right[..., :48, :])
    with pytest.raises(ValueError, match="divisible by 32"):
        model(left[..., :80], right[..., :80])
    with pytest.raises(ValueError, match=r"\(1, 2, 3, 64, 96\).*\(1, 1, 3, 64, 96\)"):
        model(left, right[:, :1])
    with pytest.raises(ValueError, match="iters"):
        model(left, right, iters=0)


def test_every_parameter_gets_a_gradient():
    model = _model("model.memory.k=2").train()
    with torch.no_grad():  # zero-initialised gates (alpha, temporal outputs) would block gradients
        for p in model.parameters():
            if p.abs().sum() == 0:
                p.normal_(0, 0.05)
    left, right = _clip(3)
    out = model(left, right, iters=4)  # 2 iterations at 1/16: the first sees disparity 0 only
    gt = torch.full((1, 3, 1, 64, 96), 3.0)
    loss, metrics = build_loss(load_config(TINY).loss)(out.predictions, out.confidences, gt, gt > 0)
    loss.backward()
    missing = [n for n, p in model.named_parameters() if p.grad is None or p.grad.abs().sum() == 0]
    assert missing == []
    assert all(torch.isfinite(p.grad).all() for p in model.parameters())
    assert all(v == v for v in metrics.values())  # no NaN


def test_tiny_width_runs():
    model = _model().eval()
    left, right = _clip(2, h=32, w=32)  # 1/16 features are 2x2
    with torch.no_grad():
        out = model(left, right, iters=2)
    assert out.disparity.shape == (1, 2, 1, 32, 32) and torch.isfinite(out.disparity).all()


@pytest.mark.parametrize("path", sorted(CONFIGS.glob("*.yaml")), ids=lambda p: p.stem)
def test_every_model_config_builds_and_runs(path):
    torch.manual_seed(0)
    model = build_model(load_config(str(path)).model).train()
    if model.num_parameters() > 5e6:
        return  # the released sizes run in the equivalence tests (eval mode)
    left, right = _clip(2, h=64, w=64)
    out = model(left, right, iters=1)
    assert len(out.predictions) == 1 and out.disparity.shape == (1, 2, 1, 64, 64)
    assert torch.isfinite(out.disparity).all()


def test_paper_and_official_presets_are_the_same_network():
    paper = build_model(load_config(str(CONFIGS / "ppmstereo.yaml")).model).state_dict()
    official = build_model(load_config(str(CONFIGS / "ppmstereo_official.yaml")).model).state_dict()
    # The paper's temporal PE is learned (a table per scale), the release's a fixed sinusoid.
    assert sorted(set(paper) - set(official)) == [f"memories.{i}.pe.table" for i in range(3)]
    assert {k: official[k].shape for k in official} == {k: paper[k].shape for k in official}


DS_TINY = [  # the DynamicStereo network at the tiny preset's sizes
    "model.context.kind=split", "model.update.corr_mixer=false", "model.update.motion_state_dim=0",
    "model.update.gru_horizontal=[3]", "model.update.upsample=convex2d", "model.update.confidence=false",
    "model.update.memory_input=false", "model.memory.policy=none",
]


def test_dynamicstereo_variant_has_no_memory_or_confidence():
    model = _model(*DS_TINY).train()
    assert all(b.conf_head is None and not b.memory_input for b in model.update_blocks)
    assert not any("to_v" in n or "alpha" in n or "state_init" in n for n, _ in model.named_parameters())
    left, right = _clip(3)
    out = model(left, right, iters=2)
    assert len(out.predictions) == 4 and out.confidences == [] and out.confidence is None
    gt = torch.full((1, 3, 1, 64, 96), 3.0)
    loss, _ = build_loss(load_config(TINY).loss)(out.predictions, out.confidences, gt, gt > 0)
    loss.backward()
    with torch.no_grad():
        missing = [n for n, p in model.named_parameters() if p.grad is None]
    assert [n for n in missing if "time_attn" not in n and "fc" not in n] == []


def test_eval_skips_nothing_the_output_needs():
    """Eval mode upsamples only the last iteration of each scale; the result equals train mode's."""
    model = _model()
    left, right = _clip(3)
    with torch.no_grad():
        full = model.train()(left, right, iters=2)
        fast = model.eval()(left, right, iters=2, return_stages=True)
    torch.testing.assert_close(fast.disparity, full.predictions[-1])
    torch.testing.assert_close(fast.stages["1/16"], full.predictions[0])
    torch.testing.assert_close(fast.stages["1/8"], full.predictions[1])
    torch.testing.assert_close(fast.confidence, full.confidences[-1])


def _freeze_after_coarsest(model: PPMStereo) -> PPMStereo:
    """Zero updates and uniform convex masks at 1/8 and 1/4: each of those stages only hands on."""
    with torch.no_grad():
        for block in model.update_blocks[1:]:
            for conv in (block.flow_head.conv2, block.mask.conv2):
                for p in conv.parameters():
                    p.zero_()
    return model


@pytest.mark.parametrize("modules", [[], [  # PPMStereo's modules; DynamicStereo's
    "model.context.kind=split", "model.memory.policy=none", "model.update.memory_input=false",
    "model.update.confidence=false", "model.update.motion_state_dim=0", "model.update.gru_horizontal=[5]",
    "model.update.upsample=convex2d", "model.update.attention_1_16=false"]])
def test_handoff_sign(modules):
    """With nothing but the hand-off after 1/16 (the convex step is then a fixed linear map), the
    release's hand-off mirrors the estimate at 1/8 and restores it at 1/4; ``consistent`` keeps it.
    """
    left, right = _clip(2)
    stages = {}
    for handoff in ("released", "consistent"):
        model = _freeze_after_coarsest(_model(f"model.handoff={handoff}", *modules)).eval()
        with torch.no_grad():
            stages[handoff] = model(left, right, iters=2, return_stages=True).stages
    rel, con = stages["released"], stages["consistent"]
    assert torch.equal(rel["1/16"], con["1/16"]) and con["1/16"].abs().max() > 0.01
    torch.testing.assert_close(rel["1/8"], -con["1/8"], atol=1e-5, rtol=0)
    torch.testing.assert_close(rel["1/4"], con["1/4"], atol=1e-5, rtol=0)
    assert (rel["1/8"] - con["1/8"]).abs().max() > 0.01


def test_handoff_presets_and_errors():
    for name in ("dynamicstereo", "ppmstereo_official", "ppmstereo"):
        assert load_config(str(CONFIGS / f"{name}.yaml")).model.handoff == "released"
    assert load_config(TINY).model.handoff == "consistent"
    with pytest.raises(ValueError, match="model.handoff must be one of"):
        _model("model.handoff=mirror")


def test_floor_pooling_needs_width_128_and_says_so():
    """pool=floor (the released arithmetic) needs 8 feature columns at 1/16: W >= 128, a clear error
    before any work; ceil (the tiny preset's) serves narrower inputs."""
    model = _model("model.corr.pool=floor").eval()
    with pytest.raises(ValueError, match=r"W=96 .*model.corr.pool=floor.*W >= 128.*model.corr.pool=ceil"):
        model(*_clip(2, w=96), iters=2)
    with torch.no_grad():
        assert model(*_clip(2, w=128), iters=2).disparity.shape == (1, 2, 1, 64, 128)
        assert torch.isfinite(_model().eval()(*_clip(2, w=32), iters=2).disparity).all()  # ceil


def test_presets_pool_as_released():
    for name, pool in [("ppmstereo", "floor"), ("ppmstereo_official", "floor"), ("dynamicstereo", "floor"),
                       ("ppmstereo_tiny", "ceil")]:
        assert load_config(str(CONFIGS / f"{name}.yaml")).model.corr.pool == pool, name
    from ppmstereo.config import ModelConfig

    assert ModelConfig().corr.pool == "floor"  # checkpoints without the key load as released
