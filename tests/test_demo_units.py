"""The demo's parts without a model: frame readers, calibration, depth, PLY, files, video, ORB check."""

import json
import re

import cv2
import numpy as np
import pytest
import torch

from ppmstereo.demo.calibration import Calibration, depth_from_disparity, read_calibration
from ppmstereo.demo.disparity_files import read_disparity, write_disparity
from ppmstereo.demo.errors import DemoError
from ppmstereo.demo.frames import ImageFolderReader, StereoSource, VideoFileReader, open_reader
from ppmstereo.demo.pointcloud import backproject, read_ply, valid_points, write_ply
from ppmstereo.demo.rectification import rectification_warnings
from ppmstereo.demo.runner import processing_size
from ppmstereo.demo.visualize import ColourRange, colourise, write_video


def _blocky(h: int, w: int, seed: int = 0) -> np.ndarray:
    """A textured RGB uint8 image with strong corners (random 4x4 blocks)."""
    small = np.random.default_rng(seed).integers(0, 256, (h // 4, w // 4, 3), dtype=np.uint8)
    return cv2.resize(small, (w, h), interpolation=cv2.INTER_NEAREST)


def _write_folder(folder, frames, ext=".png"):
    folder.mkdir(parents=True)
    for i, f in enumerate(frames):
        cv2.imwrite(str(folder / f"frame_{i}{ext}"), f[:, :, ::-1])


def test_image_folder_natural_order_and_selection(tmp_path):
    frames = [np.full((8, 12, 3), 10 * i, np.uint8) for i in range(12)]
    _write_folder(tmp_path / "L", frames)
    _write_folder(tmp_path / "R", frames)
    reader = open_reader(tmp_path / "L")
    assert isinstance(reader, ImageFolderReader) and reader.num_frames == 12 and reader.size == (8, 12)
    assert [p.name for p in reader.files[:3]] == ["frame_0.png", "frame_1.png", "frame_2.png"]  # not frame_10
    src = StereoSource(reader, open_reader(tmp_path / "R"), start=2, stride=3, max_frames=3)
    got = [(f.index, f.number, f.source_index, int(f.left[0, 0, 0])) for f in src]
    assert got == [(0, 0, 2, 20), (1, 3, 5, 50), (2, 6, 8, 80)]


def test_mismatched_and_unreadable_inputs_are_demo_errors(tmp_path):
    _write_folder(tmp_path / "L", [np.zeros((8, 12, 3), np.uint8)] * 3)
    _write_folder(tmp_path / "R_size", [np.zeros((8, 14, 3), np.uint8)] * 3)
    _write_folder(tmp_path / "R_count", [np.zeros((8, 12, 3), np.uint8)] * 2)
    left = open_reader(tmp_path / "L")
    with pytest.raises(DemoError, match=r"differ in size: .*12x8.*14x8"):
        StereoSource(left, open_reader(tmp_path / "R_size"))
    with pytest.raises(DemoError, match="differ in frame count: .* has 3, .* has 2"):
        StereoSource(left, open_reader(tmp_path / "R_count"))
    with pytest.raises(DemoError, match="input not found"):
        open_reader(tmp_path / "nothing")
    (tmp_path / "junk.mp4").write_bytes(b"not a video" * 20)
    with pytest.raises(DemoError, match="cannot open video"):
        open_reader(tmp_path / "junk.mp4")
    (tmp_path / "L" / "frame_1.png").write_bytes(b"garbage")
    with pytest.raises(DemoError, match=r"cannot read image .*frame_1.png"):
        list(open_reader(tmp_path / "L").frames([0, 1, 2]))
    _write_folder(tmp_path / "odd", [np.zeros((8, 13, 3), np.uint8)])
    with pytest.raises(DemoError, match="even width"):
        StereoSource(open_reader(tmp_path / "odd"), side_by_side=True)


def test_video_reader_counts_and_side_by_side(tmp_path):
    path = tmp_path / "sbs.mp4"
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"mp4v"), 5, (32, 16))
    for i in range(6):
        frame = np.zeros((16, 32, 3), np.uint8)
        frame[:, 16:] = 200  # the right half
        writer.write(frame)
    writer.release()
    reader = open_reader(path)
    assert isinstance(reader, VideoFileReader) and reader.num_frames == 6 and reader.size == (16, 32)
    src = StereoSource(reader, side_by_side=True, stride=2)
    frames = list(src)
    assert [f.source_index for f in frames] == [0, 2, 4] and src.size == (16, 16)
    assert frames[0].left.shape == (16, 16, 3) and frames[0].left.mean() < 20 and frames[0].right.mean() > 180


def test_processing_size_keeps_aspect():
    assert processing_size(480, 640, None) == (480, 640)
    assert processing_size(480, 640, 320) == (240, 320)
    assert processing_size(100, 60, 50) == (50, 30)
    assert processing_size(100, 60, 200) == (100, 60)


def test_json_and_middlebury_calibration(tmp_path):
    js = tmp_path / "c.json"
    js.write_text(json.dumps({"fx": 700.0, "fy": 710.0, "cx": 320.0, "cy": 240.0, "baseline": 0.12, "doffs": 2.5}))
    calib, warnings = read_calibration(js)
    assert (calib.fx, calib.fy, calib.cx, calib.cy, calib.baseline, calib.doffs) == (700, 710, 320, 240, 0.12, 2.5)
    assert warnings == []
    mb = tmp_path / "calib.txt"
    mb.write_text("cam0=[3979.911 0 1244.772; 0 3979.911 1019.507; 0 0 1]\ncam1=[3979.911 0 1369.115; 0 3979.911 "
                  "1019.507; 0 0 1]\ndoffs=124.343\nbaseline=193.001\nwidth=2964\nheight=1988\nndisp=270\n")
    calib, _ = read_calibration(mb)
    assert calib.fx == pytest.approx(3979.911) and calib.cx == pytest.approx(1244.772)
    assert calib.baseline == pytest.approx(0.193001) and calib.doffs == pytest.approx(124.343)  # mm -> m
    with pytest.raises(DemoError, match="is for 2964x1988"):
        calib.check_size(100, 200)
    js.write_text(json.dumps({"fx": 700, "fy": 700, "cx": 1, "cy": 1, "baseline_mm": 120}))
    with pytest.raises(DemoError, match="unknown keys"):
        read_calibration(js)
    js.write_text(json.dumps({"fx": 700, "fy": 700, "cx": 1, "cy": 1, "baseline": 120}))
    assert "metres" in read_calibration(js)[1][0]  # 120 m: probably millimetres
    js.write_text(json.dumps({"fx": 700, "fy": 700, "cx": 1, "cy": 1, "baseline": -0.1}))
    with pytest.raises(DemoError, match="baseline must be > 0"):
        read_calibration(js)
    with pytest.raises(DemoError, match="not found"):
        read_calibration(tmp_path / "missing.json")


def test_depth_formula_invalid_where_d_plus_doffs_not_positive():
    calib = Calibration(fx=500.0, fy=500.0, cx=2.0, cy=1.0, baseline=0.1, doffs=-1.0)
    d = np.array([[2.0, 1.0, 0.5], [11.0, 51.0, -3.0]], np.float32)
    depth = depth_from_disparity(d, calib)
    expected = np.array([[50.0, np.nan, np.nan], [5.0, 1.0, np.nan]], np.float32)
    np.testing.assert_allclose(depth, expected, rtol=1e-6)
    assert depth.dtype == np.float32


def test_point_cloud_round_trip_and_masks(tmp_path):
    calib = Calibration(fx=100.0, fy=100.0, cx=1.0, cy=0.5, baseline=0.1)
    depth = np.array([[1.0, 2.0, np.nan], [4.0, 8.0, 0.5]], np.float32)
    conf = np.array([[0.9, 0.2, 0.9], [0.9, 0.9, 0.9]], np.float32)
    mask = valid_points(depth, max_depth=5.0, confidence=conf, min_confidence=0.5)
    assert mask.tolist() == [[True, False, False], [True, False, True]]
    assert valid_points(depth).sum() == 5
    points = backproject(depth, calib, mask)
    np.testing.assert_allclose(points[1], [(0 - 1.0) * 4 / 100, (1 - 0.5) * 4 / 100, 4.0], rtol=1e-6)
    colors = np.arange(9, dtype=np.uint8).reshape(3, 3)
    write_ply(tmp_path / "c.ply", points, colors)
    p, c = read_ply(tmp_path / "c.ply")
    np.testing.assert_array_equal(p, points)
    np.testing.assert_array_equal(c, colors)


@pytest.mark.parametrize("fmt,tol", [("npy", 0.0), ("pfm", 0.0), ("png16", 1 / 512)])
def test_disparity_files_round_trip(tmp_path, fmt, tol):
    d = np.random.default_rng(0).uniform(0.1, 200.0, (7, 9)).astype(np.float32)
    d[0, 0] = -1.0
    path = write_disparity(tmp_path / "000000", d, fmt)
    back = read_disparity(path)
    assert back.shape == (7, 9) and back.dtype == np.float32
    if fmt == "png16":
        assert back[0, 0] == 0.0  # 0 = invalid (KITTI)
        d[0, 0] = 0.0
    np.testing.assert_allclose(back, d, atol=tol + 1e-7)


def test_colour_range_is_fixed_and_video_has_every_frame(tmp_path):
    rng = ColourRange()
    frames = [np.full((6, 8), v, np.float32) for v in (1.0, 5.0, 3.0)]
    for f in frames:
        rng.add(f)
    lo, hi = rng.range()
    assert (lo, hi) == (1.0, 5.0)
    np.testing.assert_array_equal(colourise(frames[2], lo, hi), colourise(np.full((6, 8), 3.0), 1.0, 5.0))
    assert not np.array_equal(colourise(frames[0], lo, hi), colourise(frames[1], lo, hi))
    lefts = [np.zeros((6, 8, 3), np.uint8)] * 3
    assert write_video(tmp_path / "v.mp4", lefts, frames, lo, hi, fps=5) == 3
    cap = cv2.VideoCapture(str(tmp_path / "v.mp4"))
    count = 0
    while cap.read()[0]:
        count += 1
    assert count == 3 and int(cap.get(cv2.CAP_PROP_FRAME_WIDTH)) == 16


def test_orb_check_warns_on_vertical_offset_and_swapped_views():
    left = _blocky(128, 256)
    right = np.roll(left, -6, axis=1)  # rectified, disparity +6 px
    assert rectification_warnings(left, right) == []
    shifted = np.roll(right, 3, axis=0)
    (warning,) = rectification_warnings(left, shifted)
    assert "does not look rectified" in warning
    offset = float(re.search(r"offset of \d+ ORB matches on the first frame is ([-+.\d]+) px", warning).group(1))
    assert offset == pytest.approx(-3.0, abs=0.5)
    swapped = rectification_warnings(right, left)
    assert len(swapped) == 1 and "swapped" in swapped[0]
    flat = np.zeros((64, 64, 3), np.uint8)
    assert "cannot check" in rectification_warnings(flat, flat)[0]


def test_synthetic_only_detection_from_the_stored_config():
    from ppmstereo.config import load_config
    from ppmstereo.demo.weights import WeightsOrigin, trained_only_on_synthetic

    root = __import__("pathlib").Path(__file__).resolve().parents[1]
    assert trained_only_on_synthetic(load_config(str(root / "configs/train/synthetic.yaml")))
    assert not trained_only_on_synthetic(load_config(str(root / "configs/train/sceneflow.yaml")))
    # converted released weights keep the preset's default data section, but were not trained on it
    converted = WeightsOrigin(("synthetic",), {"arch": "ppmstereo_official", "file": "ppmstereo.pth"})
    assert not converted.synthetic_only and "converted" in converted.describe()


def test_south_kensington_sequence_layout(tmp_path):
    from ppmstereo.demo.frames import south_kensington_readers

    seq = tmp_path / "indoor" / "seq1"
    for view in ("left", "right"):
        _write_folder(seq / "images" / view, [np.full((8, 12, 3), 7, np.uint8)] * 3)
    left, right = south_kensington_readers(seq)
    assert left.num_frames == right.num_frames == 3 and left.size == (8, 12)
    with pytest.raises(DemoError, match=r"not a South Kensington sequence.*indoor/seq1"):
        south_kensington_readers(tmp_path)  # the dataset root, not one sequence: names the sequences


def test_missing_checkpoint_says_what_to_do(tmp_path, monkeypatch):
    from ppmstereo.demo.app import run

    monkeypatch.chdir(tmp_path)
    with pytest.raises(DemoError, match=r"no checkpoint found under runs/\*/checkpoints/last.pt; run train.py first or pass --checkpoint"):
        run(["--no-progress"])


def test_max_res_disparity_is_rescaled_to_the_input_width(monkeypatch):
    """At half the input width the network's 4 px are 8 px of the input: the disparity is resized
    back and multiplied by W_in / W_proc (the confidence is resized only)."""
    import ppmstereo.demo.runner as runner
    from ppmstereo.demo.frames import ArrayReader, StereoSource
    from ppmstereo.evaluation.inference import ClipPrediction

    seen = []

    def constant(model, left, right, iters, amp, states):
        seen.append(tuple(left.shape[-2:]))
        t, _, h, w = left.shape
        return ClipPrediction(torch.full((t, 1, h, w), 4.0), torch.full((t, 1, h, w), 0.5), None)

    monkeypatch.setattr(runner, "predict_clip", constant)
    frames = np.zeros((2, 40, 80, 3), np.uint8)
    source = StereoSource(ArrayReader(frames, "l"), ArrayReader(frames.copy(), "r"), name="clip")
    out = list(runner.predict_video(torch.nn.Identity(), source, window=2, iters=1, max_res=40))
    assert set(seen) == {(20, 40)} and len(out) == 2
    assert all(p.disparity.shape == (40, 80) and np.allclose(p.disparity, 8.0) for p in out)
    assert np.allclose(out[0].confidence, 0.5)
    full = list(runner.predict_video(torch.nn.Identity(), source, window=2, iters=1, max_res=None))
    assert seen[-1] == (40, 80) and np.allclose(full[0].disparity, 4.0)
