"""PPMStereo_VDA against the released code (cocowy1/PPMStereo @69e9e5e) at the rule's weights, and
the preset's behaviour: frozen VDA, refusals, one training step.

``tests/data/vda/released_vfm.npz`` and ``released_ppmstereo_vda.npz`` were made by
``tools/make_vda_reference.py``: the release's ``MultiLevelEncoder_VFM`` on stored views and
taps, and the release's whole ``PPMStereo_VDA`` with its ``backbone`` replaced by upstream VDA's
reading-A taps (rule weights named ``backbone.*``), on ``make_clip`` (T = 2, 64x256, N = 2).
"""

import json
from pathlib import Path

import numpy as np
import pytest
import torch

from ppmstereo.config import load_config
from ppmstereo.convert.api import ARCHS
from ppmstereo.convert.mapping import convert_state_dict
from release_runner import make_clip
from ppmstereo.convert.rule_weights import rule_state_dict, rule_tensor
from ppmstereo.backbones.vda.model import VideoDepthAnythingS
from ppmstereo.encoder.vda_fpn import VFMFeatureEncoder
from ppmstereo.errors import UserError
from ppmstereo.networks import build_model
from ppmstereo.training.loop import check_frozen_weights

ROOT = Path(__file__).resolve().parents[1]
DATA = ROOT / "tests" / "data" / "vda"
PRESET = ROOT / "configs" / "model" / "ppmstereo_vda.yaml"


def _release_name(ours: str) -> str:
    """Our VFM encoder name -> the release's ``fnet.`` name (the converter's convention)."""
    return "fnet.conv1." + ours.split(".")[-1] if ours.startswith("stem.0.") else "fnet." + ours


def test_vfm_encoder_matches_release():
    ref = dict(np.load(DATA / "released_vfm.npz"))
    enc = VFMFeatureEncoder(VideoDepthAnythingS()).eval()
    sd = {k: (v if k.startswith("vda.") else rule_tensor(_release_name(k), v.shape)) for k, v in enc.state_dict().items()}
    enc.load_state_dict(sd, strict=True)
    both = torch.cat([torch.from_numpy(ref["left"]), torch.from_numpy(ref["right"])])
    with torch.no_grad():
        levels = enc.decode(both, [torch.from_numpy(ref[f"tap{i}"]) for i in range(4)])
    for (left, right), name in zip(levels, ("out16", "out8", "out4")):
        for ours, side in ((left, "left"), (right, "right")):
            theirs = ref[f"{name}_{side}"]
            assert tuple(ours.shape) == theirs.shape
            assert np.abs(ours.numpy() - theirs).max() < 1e-4 * np.abs(theirs).max(), (name, side)


def test_manifest_and_map_cover_the_release():
    arch = ARCHS["ppmstereo_vda"]
    manifest = arch.load_manifest()
    meta = json.loads((DATA / "meta.json").read_text())
    assert len(manifest.tensors) == meta["released_tensors"] == 964
    names = [t.name for t in manifest.tensors]
    assert sum(n.startswith("backbone.") for n in names) == 351
    with torch.device("meta"):
        model = build_model(load_config(PRESET).model)
    plan = convert_state_dict({t.name: torch.empty(t.shape, device="meta") for t in manifest.tensors},
                              arch.spec, model.state_dict())
    assert "feature_encoder.vda.pretrained.pos_embed" in plan and "feature_encoder.decode_4x.3.weight" in plan


@pytest.fixture(scope="module")
def converted() -> torch.nn.Module:
    """Our preset with the release's rule weights, converted by the ppmstereo_vda map; the frame
    tables (rule-random in a rule-made file) set to their sinusoid."""
    model = build_model(load_config(PRESET).model)
    released = rule_state_dict(ARCHS["ppmstereo_vda"].load_manifest())
    state = convert_state_dict(released, ARCHS["ppmstereo_vda"].spec, model.state_dict())
    vda = model.feature_encoder.vda
    state.update({f"feature_encoder.vda.{k}": v for k, v in vda.recomputed_buffers().items()})
    model.load_state_dict(state, strict=True)
    return model.eval()


def test_whole_variant_matches_release(converted):
    ref = dict(np.load(DATA / "released_ppmstereo_vda.npz"))
    clip = json.loads((DATA / "meta.json").read_text())["clip"]
    left, right = make_clip(clip["frames"], clip["height"], clip["width"], seed=int(ref["clip_seed"]))
    with torch.no_grad():
        out = converted(left, right, iters=clip["iters"])
    theirs = ref["disparity"]
    assert tuple(out.disparity.shape) == theirs.shape
    assert np.abs(theirs).max() > 0.1
    assert np.abs(out.disparity.numpy() - theirs).max() < 1e-4  # px (measured 5e-7; reading B is 8e-3 away)


def test_preset_without_weights_runs_and_refuses_training():
    cfg = load_config(PRESET)
    assert cfg.model.encoder.kind == "vda_fpn" and cfg.model.encoder.vda.weights is None
    torch.manual_seed(0)
    model = build_model(cfg.model).train()
    enc = model.feature_encoder
    assert not enc.vda.training and enc.training  # frozen part stays in eval mode
    assert all(not p.requires_grad for p in enc.vda.parameters())
    left = torch.rand(1, 2, 3, 64, 128) * 255
    with torch.no_grad():
        out = model.eval()(left, left.flip(-1), iters=2)
    assert out.disparity.shape == (1, 2, 1, 64, 128) and torch.isfinite(out.disparity).all()
    with pytest.raises(UserError, match=r"model\.encoder\.vda\.weights"):
        check_frozen_weights(model)


def test_feature_dim_contradiction_is_refused():
    cfg = load_config(PRESET, ["model.encoder.feature_dim=128", "model.hidden_dim=64", "model.context_dim=64"])
    with pytest.raises(ValueError, match=r"feature_dim=128 contradicts.*model\.encoder\.stem_channels"):
        build_model(cfg.model)


def test_t33_is_refused_with_the_option():
    cfg = load_config(PRESET, ["model.context.kind=cnn", "model.encoder.sst_depth=1", "model.corr.pool=ceil"])
    model = build_model(cfg.model).eval()
    x = torch.zeros(1, 33, 3, 64, 64)
    with pytest.raises(ValueError, match=r"32-frame position table.*eval\.kernel_size"):
        model(x, x, iters=2)


def test_one_training_step_with_weights(tmp_path):
    """A tiny vda_fpn model (SST depth 1, CNN context) with a VDA file: every trainable parameter
    gets a finite gradient, VDA none, and the file's SHA-256 is what the encoder records."""
    torch.manual_seed(0)
    path = tmp_path / "video_depth_anything_vits.pth"
    torch.save(VideoDepthAnythingS().state_dict(), path)
    cfg = load_config(PRESET, [f"model.encoder.vda.weights={path}", "model.context.kind=cnn",
                               "model.context.base_channels=16", "model.encoder.sst_depth=1"])
    model = build_model(cfg.model).train()
    check_frozen_weights(model)  # loaded: nothing missing
    src = model.feature_encoder.weights_source()
    from ppmstereo.hashing import sha256_of

    assert src == {"path": str(path), "sha256": sha256_of(path)}
    from ppmstereo.training.checkpoint import frozen_weight_sources

    assert frozen_weight_sources(model) == {"feature_encoder": src}  # what a training checkpoint stores
    left = torch.rand(1, 2, 3, 64, 128) * 255
    out = model(left, left.roll(4, dims=-1), iters=2)
    loss = sum(p.abs().mean() for p in out.predictions) + sum(c.mean() for c in out.confidences)
    loss.backward()
    trainable = [(n, p) for n, p in model.named_parameters() if p.requires_grad]
    assert trainable and all(p.grad is not None and torch.isfinite(p.grad).all() for _, p in trainable), [
        n for n, p in trainable if p.grad is None]
    assert all(p.grad is None for p in model.feature_encoder.vda.parameters())


def test_train_refuses_without_vda_weights_before_any_step(tmp_path):
    import subprocess
    import sys

    cfg = tmp_path / "vda.yaml"
    cfg.write_text(f"base: [{PRESET}, {ROOT / 'configs' / 'data' / 'synthetic.yaml'}]\n"
                   f"run: {{name: vda, dir: {tmp_path / 'runs'}}}\ntrain: {{steps: 1, device: cpu}}\n")
    proc = subprocess.run([sys.executable, str(ROOT / "train.py"), "--config", str(cfg), "model.context.kind=cnn"],
                          cwd=tmp_path, capture_output=True, text=True, timeout=300)
    assert proc.returncode != 0
    assert "model.encoder.vda.weights" in proc.stderr + proc.stdout
    assert not list((tmp_path / "runs").rglob("*.pt"))  # no step, no checkpoint


def test_vda_runs_in_fp32_under_bf16_autocast():
    """As released: VDA outside the autocast region (fp32), the VFM decoder inside it (bf16)."""
    enc = VFMFeatureEncoder(VideoDepthAnythingS()).eval()
    images = torch.rand(4, 3, 64, 64) * 2 - 1  # 2 views x 2 frames
    with torch.autocast("cpu", dtype=torch.bfloat16):
        taps = enc.vda_taps(images, frames=2)
        levels = enc(images[:2], images[2:], frames=2)
    assert all(t.dtype == torch.float32 and not t.requires_grad for t in taps)
    assert [tuple(t.shape[-2:]) for t in taps] == [(16, 16), (8, 8), (4, 4), (2, 2)]
    assert levels[0][0].dtype == torch.bfloat16 and levels[2][0].shape == (2, 256, 16, 16)
    fp32 = enc.vda_taps(images, frames=2)
    assert all(torch.equal(a, b) for a, b in zip(taps, fp32))


def test_checkpoint_rebuilds_without_the_vda_file(tmp_path):
    """A checkpoint carries the frozen tensors: it loads where the VDA file it was trained with
    is gone (as with the ConvNeXt file), with those tensors, not random ones."""
    from ppmstereo.checkpoint import save_model_checkpoint
    from ppmstereo.model_loading import build_model_from_checkpoint

    torch.manual_seed(1)
    path = tmp_path / "vda.pth"
    torch.save(VideoDepthAnythingS().state_dict(), path)
    cfg = load_config(PRESET, [f"model.encoder.vda.weights={path}", "model.context.kind=cnn",
                               "model.context.base_channels=16", "model.encoder.sst_depth=1"])
    model = build_model(cfg.model)
    ckpt = save_model_checkpoint(tmp_path / "run.pt", model.state_dict(), cfg)
    path.unlink()
    with pytest.raises(FileNotFoundError, match=r"vda\.pth \(model\.encoder\.vda\.weights\)"):
        build_model(cfg.model)  # building from the config alone needs the file
    rebuilt, stored = build_model_from_checkpoint(ckpt)
    assert stored.model.encoder.vda.weights == str(path)  # the record stays as trained
    name = "feature_encoder.vda.head.projects.0.weight"
    assert torch.equal(rebuilt.state_dict()[name], model.state_dict()[name])
