"""Every loader on a fake tree in its exact real layout: shapes, values, masks, counts, errors."""

import gzip
import json
from pathlib import Path

import numpy as np
import pytest
import torch

from ppmstereo.config import load_config
from ppmstereo.data import build_dataset, collate_stereo, io
from ppmstereo.data.dynamic_replica import DynamicReplica
from ppmstereo.data.errors import DatasetFormatError
from ppmstereo.data.sceneflow import SceneFlow
from ppmstereo.data.sintel import SintelStereo
from ppmstereo.data.south_kensington import SouthKensington

from _scripts import load_script

H, W = 8, 12


def _img(value):
    return np.full((H, W, 3), value, np.uint8)


# ---------------------------------------------------------------------------------------------
# SceneFlow
# ---------------------------------------------------------------------------------------------


def _sf_sequence(root, subset, rel, n, passes=("clean",), base=10.0):
    for p in passes:
        for cam in ("left", "right"):
            for t in range(n):
                io.write_image(root / subset / f"frames_{p}pass" / rel / cam / f"{t + 6:04d}.png", _img(t))
    for t in range(n):
        io.write_pfm(root / subset / "disparity" / rel / "left" / f"{t + 6:04d}.pfm",
                     np.full((H, W), base + t, np.float32), little_endian=t % 2 == 0)


def _sf_tree(root, n=10):
    _sf_sequence(root, "FlyingThings3D", "TRAIN/A/0000", n)
    _sf_sequence(root, "FlyingThings3D", "TEST/A/0000", n)
    _sf_sequence(root, "Monkaa", "a_rain_of_stones_x2", 4)
    _sf_sequence(root, "Driving", "15mm_focallength/scene_forwards/fast", 3)


def test_sceneflow_train_clips_reversed_and_values(tmp_path):
    _sf_tree(tmp_path)
    ds = SceneFlow(tmp_path, "train", sample_len=3)
    # windows 0..N-L inclusive, each forward + reversed: FT3D 8, Monkaa 2, Driving 1
    assert len(ds) == 2 * (8 + 2 + 1)
    fwd, rev = ds[0], ds[1]
    assert fwd["left"].shape == (3, 3, H, W) and fwd["disparity"].shape == (3, 1, H, W)
    assert fwd["meta"] == {"dataset": "sceneflow", "sequence": "FlyingThings3D/clean/TRAIN/A/0000", "frames": [6, 7, 8]}
    assert rev["meta"]["frames"] == [8, 7, 6]
    assert fwd["disparity"][:, 0, 0, 0].tolist() == [10.0, 11.0, 12.0] and fwd["valid"].all()
    assert rev["left"][0, 0, 0, 0] == 2.0
    # sample_len == seq_len yields a clip (DynamicStereo's off-by-one fixed)
    assert len(SceneFlow(tmp_path, "train", sample_len=10, subsets=["FlyingThings3D"])) == 2


def test_sceneflow_test_split_and_things_subset(tmp_path):
    _sf_tree(tmp_path)
    ds = SceneFlow(tmp_path, "test", sample_len=-1, passes=["clean"])
    assert len(ds) == 1 and ds[0]["left"].shape[0] == 10
    assert len(SceneFlow(tmp_path, "test", sample_len=4)) == 2  # non-overlapping chunks
    with pytest.raises(DatasetFormatError, match="40"):
        SceneFlow(tmp_path, "test", sample_len=-1, things_test_subset=True)
    for i in range(1, 45):
        _sf_sequence(tmp_path, "FlyingThings3D", f"TEST/{'ABC'[i % 3]}/{i:04d}", 1)
    sub = SceneFlow(tmp_path, "test", sample_len=-1, things_test_subset=True, first_n_frames=1)
    names = [c.sequence for c in sub.clips]
    dirs = sorted(p.parent for p in (tmp_path / "FlyingThings3D/frames_cleanpass").glob("TEST/*/*/left"))
    keep = sorted(np.random.RandomState(1000).permutation(len(dirs))[:40])
    assert names == [f"FlyingThings3D/clean/{d.relative_to(tmp_path / 'FlyingThings3D/frames_cleanpass').as_posix()}"
                     for d in (dirs[i] for i in keep)]


def test_sceneflow_errors(tmp_path):
    with pytest.raises(FileNotFoundError, match="expected layout"):
        SceneFlow(tmp_path / "nope", "train")
    _sf_tree(tmp_path)
    with pytest.raises(FileNotFoundError, match="frames_finalpass"):
        SceneFlow(tmp_path, "train", passes=["final"])
    (tmp_path / "Monkaa/frames_cleanpass/a_rain_of_stones_x2/right/0009.png").unlink()
    with pytest.raises(DatasetFormatError, match="left/right"):
        SceneFlow(tmp_path, "train", sample_len=2)
    with pytest.raises(DatasetFormatError, match="shorter than sample_len"):
        SceneFlow(tmp_path, "train", sample_len=5, subsets=["Driving"])
    ds = SceneFlow(tmp_path, "test", sample_len=2)
    (tmp_path / "FlyingThings3D/disparity/TEST/A/0000/left/0006.pfm").write_bytes(b"Pf\n12 8\n-1\n")
    with pytest.raises(DatasetFormatError, match="0006.pfm"):
        ds[0]


# ---------------------------------------------------------------------------------------------
# Sintel
# ---------------------------------------------------------------------------------------------


def _sintel_tree(root, scenes=("alley_1", "market_2"), n=3):
    tr = root / "training"
    for s in scenes:
        for t in range(1, n + 1):
            f = f"frame_{t:04d}.png"
            for p in ("clean", "final"):
                io.write_image(tr / f"{p}_left" / s / f, _img(10 * t))
                io.write_image(tr / f"{p}_right" / s / f, _img(10 * t + 1))
            d = np.full((H, W), 5.5, np.float32)
            d[0, 0] = 0.0
            io.write_sintel_disparity(tr / "disparities" / s / f, d)
            occ = np.zeros((H, W), bool)
            occ[1, :] = True
            io.write_occlusion(tr / "occlusions" / s / f, occ)


def test_sintel_whole_scenes_and_mask(tmp_path):
    _sintel_tree(tmp_path)
    ds = SintelStereo(tmp_path, passes=["clean", "final"])
    assert len(ds) == 4
    s = ds[3]
    assert s["meta"] == {"dataset": "sintel", "sequence": "final/market_2", "frames": [1, 2, 3]}
    assert s["left"].shape == (3, 3, H, W)
    v = s["valid"][:, 0]
    assert not v[:, 0, 0].any() and not v[:, 1].any() and v[:, 2:].all()
    assert (s["disparity"][:, 0][v] == 5.5).all() and (s["disparity"][:, 0][~v] == 0).all()
    assert len(SintelStereo(tmp_path, sequences=["alley_1"], first_n_frames=2)) == 1


def test_sintel_errors(tmp_path):
    with pytest.raises(FileNotFoundError, match="clean_left"):
        SintelStereo(tmp_path)
    _sintel_tree(tmp_path)
    (tmp_path / "training/occlusions/alley_1/frame_0003.png").unlink()
    with pytest.raises(DatasetFormatError, match="occlusions"):
        SintelStereo(tmp_path)


# ---------------------------------------------------------------------------------------------
# Dynamic Replica
# ---------------------------------------------------------------------------------------------


def _dr_tree(root, split="train", seqs=(("seq_a", 20),), with_depth=True, fmt="ndc_isotropic"):
    anns = []
    base = root / split
    for name, n in seqs:
        for cam, tx in (("left", 0.25), ("right", 0.33)):
            d = f"{name}_source_{cam}"
            for t in range(n):
                img = f"{d}/images/{d}-{t:04d}.png"
                dep = f"{d}/depths/{d}_{t:04d}.geometric.png"
                io.write_image(base / img, _img(t))
                if with_depth:
                    io.write_dr_depth(base / dep, np.full((H, W), 2.0 + t, np.float32))
                f, p = ((2.0, 2.0), (0.05, -0.1)) if fmt == "ndc_isotropic" else ((2.0 * 4 / 6, 2.0), (0.0, 0.0))
                anns.append({
                    "sequence_name": name, "camera_name": cam, "frame_number": t, "frame_timestamp": t / 30,
                    "image": {"path": img, "size": [H, W]},
                    "depth": {"path": dep, "scale_adjustment": 1.0, "mask_path": None},
                    "mask": {"path": f"{d}/masks/{t:04d}.png", "mass": 1.0},
                    "viewpoint": {"R": np.eye(3).tolist(), "T": [tx, -0.1, 1.5], "focal_length": list(f),
                                  "principal_point": list(p), "intrinsics_format": fmt},
                    "meta": {"extra": "ignored"},
                })
    anns = anns[::-1]  # file order must not matter: sorted by frame_number
    with gzip.open(base / f"frame_annotations_{split}.jgz", "wt", encoding="utf8") as fh:
        json.dump(anns, fh)


def test_dynamic_replica_train_strides_per_epoch(tmp_path):
    _dr_tree(tmp_path)
    ds = DynamicReplica(tmp_path, "train", sample_len=3, seed=0)
    assert len(ds) == len([r for r in range(0, 20, 3) if r + 3 < 20])  # 6 starts: 0..15
    s = ds[0]
    # S = fx * B = (2 * min(8, 12) / 2) * 0.08 = 8 * 0.08 = 0.64 ; d = S / (2 + t)
    frames = s["meta"]["frames"]
    stride = frames[1] - frames[0]
    assert frames == [0, stride, 2 * stride] and 1 <= stride <= 5
    np.testing.assert_allclose(s["disparity"][:, 0, 0, 0].numpy(), [0.64 / (2 + f) for f in frames], rtol=1e-5)
    assert s["valid"].all() and s["left"][1, 0, 0, 0] == frames[1]

    def strides(epoch):
        ds.set_epoch(epoch)
        return [c.frames[1] - c.frames[0] for c in ds.clips]

    a, b = strides(0), strides(1)
    assert a != b and strides(0) == a and len(ds) == 6
    for c in ds.clips:
        assert c.frames[0] % 3 == 0 and c.frames[0] + (c.frames[1] - c.frames[0]) * 3 < 20
    other = DynamicReplica(tmp_path, "train", sample_len=3, seed=0)
    other.set_epoch(1)
    ds.set_epoch(1)
    assert [c.frames for c in other.clips] == [c.frames for c in ds.clips]


def test_dynamic_replica_eval_first_frames_and_norm_bounds(tmp_path):
    _dr_tree(tmp_path, "test", seqs=(("seq_a", 6), ("seq_b", 5)), fmt="ndc_norm_image_bounds")
    ds = DynamicReplica(tmp_path, "test", sample_len=5)
    assert len(ds) == 2 and [c.frames for c in ds.clips] == [[0, 1, 2, 3, 4]] * 2
    # ndc_norm_image_bounds: fx = f_x * W/2 = (8/6) * 6 = 8 -> same S = 0.64
    assert ds[1]["disparity"][0, 0, 0, 0] == pytest.approx(0.32, rel=1e-5)
    assert ds[0]["meta"]["sequence"] == "seq_a"
    with pytest.raises(DatasetFormatError, match="seq_b.*5 frames"):
        DynamicReplica(tmp_path, "test", sample_len=6)
    assert len(DynamicReplica(tmp_path, "test", sample_len=-1, sequences=["seq_b"])[0]["left"]) == 5


def test_dynamic_replica_tiled_windows_for_a_non_train_split(tmp_path):
    """The release trains on DR valid in non-overlapping 5-frame windows, a partial one dropped."""
    _dr_tree(tmp_path, "valid", seqs=(("seq_a", 12), ("seq_b", 5)))
    ds = DynamicReplica(tmp_path, "valid", sample_len=5, windows="tiled")
    assert [(c.sequence, c.frames) for c in ds.clips] == [
        ("seq_a", [0, 1, 2, 3, 4]), ("seq_a", [5, 6, 7, 8, 9]), ("seq_b", [0, 1, 2, 3, 4])]
    assert len(DynamicReplica(tmp_path, "valid", sample_len=5)) == 2  # first: one per sequence
    with pytest.raises(ValueError, match="windows"):
        DynamicReplica(tmp_path, "valid", sample_len=5, windows="sliding")
    with pytest.raises(ValueError, match="tiled"):
        DynamicReplica(tmp_path, "valid", sample_len=-1, windows="tiled")
    (tmp_path / "s.yaml").write_text("data:\n  test:\n    - {name: sintel, split: test, windows: tiled}\n")
    with pytest.raises(ValueError, match=r"data.test\[0\].windows='tiled' is not an option of 'sintel' \(it reads passes\)"):
        build_dataset(load_config(str(tmp_path / "s.yaml")).data, "test")


def test_dynamic_replica_depth_optional_outside_train_and_errors(tmp_path):
    _dr_tree(tmp_path, "valid", seqs=(("seq_a", 4),), with_depth=False)
    ds = DynamicReplica(tmp_path, "valid", sample_len=4)
    s = ds[0]
    assert "disparity" not in s and s["left"].shape == (4, 3, H, W)
    _dr_tree(tmp_path, "train", seqs=(("seq_a", 4),), with_depth=False)
    with pytest.raises(FileNotFoundError, match="depth"):
        DynamicReplica(tmp_path, "train", sample_len=2)
    with pytest.raises(FileNotFoundError, match="frame_annotations_test.jgz"):
        DynamicReplica(tmp_path, "test")
    _dr_tree(tmp_path / "x", "test", seqs=(("seq_a", 4),))
    next((tmp_path / "x/test/seq_a_source_right/images").glob("*0002.png")).unlink()
    with pytest.raises(FileNotFoundError, match="0002.png"):
        DynamicReplica(tmp_path / "x", "test", sample_len=4)


def test_dynamic_replica_negative_baseline_raises(tmp_path):
    _dr_tree(tmp_path, "test", seqs=(("seq_a", 2),))
    path = tmp_path / "test/frame_annotations_test.jgz"
    anns = io.load_dr_annotations(path)
    for a in anns:
        a["viewpoint"]["T"][0] = 0.25 if a["camera_name"] == "right" else 0.33
    with gzip.open(path, "wt", encoding="utf8") as fh:
        json.dump(anns, fh)
    with pytest.raises(DatasetFormatError, match="baseline"):
        DynamicReplica(tmp_path, "test", sample_len=2)


# ---------------------------------------------------------------------------------------------
# South Kensington
# ---------------------------------------------------------------------------------------------


def test_south_kensington_no_gt(tmp_path):
    for group, seq, n in (("indoor", "kitchen", 4), ("outdoor", "street", 3)):
        for cam in ("left", "right"):
            for t in range(n):
                io.write_image(tmp_path / group / seq / "images" / cam / f"{t:06d}.png", _img(t))
        (tmp_path / group / seq / "calib.txt").write_text("Intrinsic: ...\n")
    ds = SouthKensington(tmp_path)
    assert len(ds) == 2 and set(ds[0]) == {"left", "right", "meta"}
    assert ds[0]["meta"]["sequence"] == "indoor/kitchen"
    batch = collate_stereo([ds[1]])
    assert batch.disparity is None and batch.left.shape == (1, 3, 3, H, W)
    with pytest.raises(FileNotFoundError, match="images/left"):
        SouthKensington(tmp_path / "indoor" / "kitchen" / "images")


# ---------------------------------------------------------------------------------------------
# Registry over real layouts; make_synthetic end to end
# ---------------------------------------------------------------------------------------------


def test_build_dataset_mixture_from_config(tmp_path):
    _sf_tree(tmp_path / "sf")
    _dr_tree(tmp_path / "dr")
    (tmp_path / "m.yaml").write_text(
        "data:\n  train:\n    - {name: sceneflow, split: train, sample_len: 3, subsets: [Monkaa]}\n"
        "    - {name: dynamic_replica, split: train, sample_len: 3, repeat: 2}\n"
        f"  roots: {{sceneflow: {tmp_path / 'sf'}, dynamic_replica: {tmp_path / 'dr'}}}\n"
    )
    cfg = load_config(str(tmp_path / "m.yaml"))
    ds = build_dataset(cfg.data, "train")
    assert len(ds) == 4 + 2 * 6
    ds.set_epoch(3)
    assert ds[0]["meta"]["dataset"] == "sceneflow" and ds[-1]["meta"]["dataset"] == "dynamic_replica"
    missing = load_config(None, [f"data.roots.sintel={tmp_path / 'none'}"])
    (tmp_path / "s.yaml").write_text("data:\n  test:\n    - {name: sintel, split: test}\n"
                                     f"  roots: {{sintel: {tmp_path / 'none'}}}\n")
    with pytest.raises(FileNotFoundError, match="none"):
        build_dataset(load_config(str(tmp_path / "s.yaml")).data, "test")
    assert missing.data.roots.sintel.endswith("none")


def _load_script():
    return load_script("tools/make_synthetic.py", "make_synthetic")


@pytest.mark.parametrize("layout", ["sceneflow", "sintel"])
def test_make_synthetic_round_trip_through_real_loaders(tmp_path, layout):
    from ppmstereo.data.synthetic import SyntheticStereoVideo

    _load_script().main(["--out", str(tmp_path), "--split", "test", "--layout", layout,
                         "--num", "2", "--frames", "3", "--height", "32", "--width", "64"])
    if layout == "sceneflow":
        ds = SceneFlow(tmp_path, "test", sample_len=-1, passes=["clean", "final"])
    else:
        ds = SintelStereo(tmp_path, passes=["clean", "final"])
    assert len(ds) == 4
    ref = SyntheticStereoVideo("test", 2, 3, 32, 64, seed=0, clean=True)[1]
    got = ds[1]  # clean pass, second sequence
    assert got["left"].shape == ref["left"].shape
    assert (got["left"] - ref["left"]).abs().max() <= 0.5  # uint8 rounding
    if layout == "sceneflow":
        assert torch.equal(got["disparity"], ref["disparity"])
    else:
        v = got["valid"]
        assert torch.equal(v, ~ref["occlusion"])
        assert (got["disparity"][v] - ref["disparity"][v]).abs().max() <= 2**-14
