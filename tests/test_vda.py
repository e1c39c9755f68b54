"""Video Depth Anything Small, our port, against upstream's code (DepthAnything/Video-Depth-Anything
@4f5ae23) at the equivalence rule's weights.

``tests/data/vda/upstream_vda.npz`` was made by ``tools/make_vda_reference.py`` from a clone:
upstream's ``forward`` and its head tensors on two stored inputs (B = 1, T = 3, 28x56 and B = 2,
T = 2, 42x28), weights by ``rule_tensor("backbone." + name)`` (the frame tables keep their sinusoid).
"""

from pathlib import Path

import numpy as np
import pytest
import torch

from ppmstereo.convert.rule_weights import rule_tensor
from ppmstereo.backbones.vda.model import TAPS, VideoDepthAnythingS, mixes_frames, release_input
from ppmstereo.backbones.vda.weights import load_vda_weights

DATA = Path(__file__).resolve().parent / "data" / "vda"
REL_TOL = 1e-4  # max |ours - upstream| / max |upstream|


def rule_vda() -> VideoDepthAnythingS:
    net = VideoDepthAnythingS().eval()
    sd = {k: (v if k.endswith(".pe") else rule_tensor("backbone." + k, v.shape)) for k, v in net.state_dict().items()}
    net.load_state_dict(sd, strict=True)
    return net


@pytest.fixture(scope="module")
def vda() -> VideoDepthAnythingS:
    return rule_vda()


@pytest.fixture(scope="module")
def ref() -> dict:
    return dict(np.load(DATA / "upstream_vda.npz"))


def rel_err(ours: torch.Tensor, theirs: np.ndarray) -> float:
    assert tuple(ours.shape) == theirs.shape, (tuple(ours.shape), theirs.shape)
    scale = float(np.abs(theirs).max())
    assert scale > 1e-3  # the reference is not trivially zero
    return float(np.abs(ours.numpy() - theirs).max()) / scale


@pytest.mark.parametrize("case", ["vda_a", "vda_b"])
def test_depth_matches_upstream(vda, ref, case):
    x = torch.from_numpy(ref[f"{case}/input"])
    with torch.no_grad():
        depth = vda.depth(x)
    assert rel_err(depth, ref[f"{case}/depth"]) < REL_TOL


@pytest.mark.parametrize("case", ["vda_a", "vda_b"])
@pytest.mark.parametrize("taps", sorted(TAPS))
def test_taps_match_upstream(vda, ref, case, taps):
    x = torch.from_numpy(ref[f"{case}/input"])
    with torch.no_grad():
        maps = vda.features(x, taps)
    b, t, _, h, w = x.shape
    grid = (h // 14, w // 14)
    expected = [(4 * grid[0], 4 * grid[1]), (2 * grid[0], 2 * grid[1]), grid, ((grid[0] + 1) // 2, (grid[1] + 1) // 2)]
    for name, m, size in zip(TAPS[taps], maps, expected):
        assert m.shape == (b * t, 64, *size), name
        assert rel_err(m, ref[f"{case}/{name}"]) < REL_TOL, name


def test_state_dict_is_upstreams_manifest():
    """351 entries (343 parameters + 8 persistent frame tables), 29,035,137 parameter values."""
    net = VideoDepthAnythingS()
    sd = net.state_dict()
    assert len(sd) == 351
    assert sum(p.numel() for p in net.parameters()) == 29_035_137
    assert len([k for k in sd if k.endswith(".pos_encoder.pe")]) == 8
    assert sd["pretrained.pos_embed"].shape == (1, 1370, 384)
    assert "pretrained.mask_token" in sd and "head.scratch.refinenet4.resConfUnit1.conv1.weight" in sd
    assert sd["head.motion_modules.1.temporal_transformer.transformer_blocks.0.ff.net.0.proj.weight"].shape == (3072, 384)
    ref = dict(np.load(DATA / "upstream_vda.npz"))
    assert sorted(k.split("/")[1] for k in ref if k.startswith("vda_a/")) == sorted(
        ["input", "depth", *{n for v in TAPS.values() for n in v}])


@pytest.mark.parametrize("taps", sorted(TAPS))
def test_temporal_reach_of_the_taps(vda, taps):
    """A change in left frame 0 reaches left frame 2 exactly at the taps that mix frames, never the
    right view (the two views are separate clips)."""
    gen = torch.Generator().manual_seed(0)
    x = torch.randn(2, 3, 3, 28, 28, generator=gen)  # clip 0 = left view, clip 1 = right view
    y = x.clone()
    y[0, 0] += torch.randn(3, 28, 28, generator=gen)
    with torch.no_grad():
        a, b = vda.features(x, taps), vda.features(y, taps)
    for mixes, ta, tb in zip(mixes_frames(taps), a, b):
        ta, tb = ta.unflatten(0, (2, 3)), tb.unflatten(0, (2, 3))
        assert (ta[0, 0] - tb[0, 0]).abs().max() > 1e-4  # the changed frame itself
        moved = float((ta[0, 2] - tb[0, 2]).abs().max())
        assert (moved > 1e-5) if mixes else (moved == 0.0)
        assert torch.equal(ta[1], tb[1])


def test_33_frames_is_a_one_line_error(vda):
    with pytest.raises(ValueError, match=r"32-frame position table.*T=33.*eval.kernel_size") as err:
        vda.features(torch.zeros(1, 33, 3, 14, 14))
    assert "\n" not in str(err.value)
    with torch.no_grad():
        assert vda.features(torch.zeros(1, 32, 3, 14, 14))[3].shape == (32, 64, 1, 1)


def test_release_input_resizes_to_the_patch_grid():
    x = torch.rand(3, 3, 64, 128) * 2 - 1
    assert release_input(x).shape == (3, 3, 56, 112)  # 4 x 8 patches = H/16 x W/16
    norm = release_input(torch.ones(1, 3, 32, 32), "imagenet")  # white -> (1 - mean) / std
    assert torch.allclose(norm[0, :, 0, 0], torch.tensor([(1 - 0.485) / 0.229, (1 - 0.456) / 0.224, (1 - 0.406) / 0.225]))
    with pytest.raises(ValueError, match="normalize"):
        release_input(x, "zscore")


def _save(tmp_path: Path, state, name="vda.pth") -> Path:
    path = tmp_path / name
    torch.save(state, path)
    return path


def test_loader_accepts_the_official_layouts(tmp_path):
    sd = rule_vda().state_dict()
    for i, state in enumerate([sd, {"model": sd}, {"state_dict": {f"module.{k}": v for k, v in sd.items()}},
                               {f"backbone.{k}": v for k, v in sd.items()}]):
        net = VideoDepthAnythingS()
        path = _save(tmp_path, state, f"f{i}.pth")
        digest = load_vda_weights(net, path)
        assert len(digest) == 64
        assert torch.equal(net.state_dict()["head.projects.0.weight"], sd["head.projects.0.weight"])


def test_loader_reports_keys_and_guesses_the_file(tmp_path):
    sd = VideoDepthAnythingS().state_dict()
    net = VideoDepthAnythingS()
    missing = {k: v for k, v in sd.items() if not k.startswith("head.scratch.output_conv2")}
    with pytest.raises(ValueError, match=r"vda\.pth.*model\.encoder\.vda\.weights.*4 missing \[head\.scratch\.output_conv2"):
        load_vda_weights(net, _save(tmp_path, missing))
    image_v2 = {k: v for k, v in sd.items() if ".motion_modules." not in k}
    with pytest.raises(ValueError, match="image Depth-Anything-V2 Small"):
        load_vda_weights(net, _save(tmp_path, image_v2))
    base = dict(sd, **{"pretrained.cls_token": torch.zeros(1, 1, 768)})
    with pytest.raises(ValueError, match=r"1 mismatched \[pretrained\.cls_token.*Video Depth Anything Base"):
        load_vda_weights(net, _save(tmp_path, base))
    with pytest.raises(FileNotFoundError, match=r"nowhere\.pth \(model\.encoder\.vda\.weights\)"):
        load_vda_weights(net, tmp_path / "nowhere.pth")
    (tmp_path / "junk.pth").write_bytes(b"not a torch file")
    with pytest.raises(ValueError, match=r"junk\.pth"):
        load_vda_weights(net, tmp_path / "junk.pth")


def test_loader_checks_the_frame_tables(tmp_path):
    sd = VideoDepthAnythingS().state_dict()
    name = "head.motion_modules.2.temporal_transformer.transformer_blocks.0.attention_blocks.1.pos_encoder.pe"
    sd[name] = sd[name] + 0.01
    net = VideoDepthAnythingS()
    before = net.state_dict()["head.projects.0.weight"].clone()
    with pytest.raises(ValueError, match=r"1 stored frame-position tables differ.*motion_modules\.2"):
        load_vda_weights(net, _save(tmp_path, sd))
    assert torch.equal(net.state_dict()["head.projects.0.weight"], before)  # nothing was copied
