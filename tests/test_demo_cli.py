"""``scripts/demo.py`` end to end on tiny videos written under tmp_path, with the tiny preset's
random weights saved as a checkpoint (so these tests check plumbing, not accuracy)."""

import json
from pathlib import Path

import cv2
import numpy as np
import pytest
import torch
from omegaconf import OmegaConf

from ppmstereo.cli import run_cli
from ppmstereo.config import load_config
from ppmstereo.demo.app import run
from ppmstereo.demo.pointcloud import read_ply
from ppmstereo.evaluation.inference import streaming_inference, windowed_inference
from ppmstereo.networks import build_model
from ppmstereo.checkpoint import save_checkpoint

ROOT = Path(__file__).resolve().parents[1]
T, H, W = 9, 24, 40


@pytest.fixture(scope="module", autouse=True)
def one_thread():
    """These clips are tiny: one thread is as fast, and a busy shared CPU does not slow it down."""
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


@pytest.fixture(scope="module")
def checkpoint(tmp_path_factory):
    cfg = load_config(str(ROOT / "configs/model/ppmstereo_tiny.yaml"))
    torch.manual_seed(0)
    model = build_model(cfg.model)
    path = tmp_path_factory.mktemp("ckpt") / "runs" / "tiny" / "checkpoints" / "last.pt"
    save_checkpoint(path, {"config": OmegaConf.to_container(cfg, resolve=True), "model": model.state_dict()})
    return path


@pytest.fixture(scope="module")
def video():
    """``T`` textured RGB frames per view, the right view shifted by 3 px, moving 1 px a frame."""
    rng = np.random.default_rng(0)
    base = cv2.resize(rng.integers(0, 256, (H // 4, 30, 3), dtype=np.uint8), (120, H), interpolation=cv2.INTER_NEAREST)
    left = np.stack([base[:, 10 + t : 10 + t + W] for t in range(T)])
    right = np.stack([base[:, 13 + t : 13 + t + W] for t in range(T)])
    return left, right


def _folder(path, frames):
    path.mkdir(parents=True)
    for i, f in enumerate(frames):
        cv2.imwrite(str(path / f"{i:04d}.png"), f[:, :, ::-1])
    return path


def _mp4(path, frames):
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"mp4v"), 10, (frames.shape[2], frames.shape[1]))
    for f in frames:
        writer.write(np.ascontiguousarray(f[:, :, ::-1]))
    writer.release()
    return path


def _mp4_frames(path):
    cap = cv2.VideoCapture(str(path))
    count = 0
    while cap.read()[0]:
        count += 1
    return count


def _tensor(frames):
    return torch.from_numpy(frames).permute(0, 3, 1, 2).float()


def _numbers(folder, suffix=".npy"):
    return sorted(int(p.stem) for p in Path(folder).glob(f"*{suffix}"))


def test_windowed_folder_equals_windowed_inference(tmp_path, checkpoint, video):
    left, right = video[0][:6], video[1][:6]  # windows [0, 4) [2, 6) [4, 6) of window 4, stride 2
    out = tmp_path / "out"
    argv = ["--left", str(_folder(tmp_path / "L", left)), "--right", str(_folder(tmp_path / "R", right)),
            "--checkpoint", str(checkpoint), "--out", str(out), "--window", "4", "--iters", "1", "--no-progress"]
    meta = run(argv)
    assert _numbers(out / "disparity") == list(range(6))  # none lost, none twice
    got = np.stack([np.load(out / "disparity" / f"{i:06d}.npy") for i in range(6)])
    assert got.dtype == np.float32 and got.shape == (6, H, W)
    from ppmstereo.model_loading import build_model_from_checkpoint

    model, _ = build_model_from_checkpoint(checkpoint)
    ref = windowed_inference(model, _tensor(left), _tensor(right), kernel_size=4, iters=1)
    np.testing.assert_allclose(got, ref[:, 0].numpy(), atol=1e-5)
    assert _mp4_frames(out / "disparity.mp4") == 6 and meta["video_frames"] == 6
    assert [f["number"] for f in meta["frames"]] == list(range(6)) and meta["trained_only_on_synthetic"]


def test_streaming_mp4_with_max_res_selection_at_input_resolution(tmp_path, checkpoint, video):
    left, right = video
    out = tmp_path / "out"
    argv = ["--left", str(_mp4(tmp_path / "l.mp4", left)), "--right", str(_mp4(tmp_path / "r.mp4", right)),
            "--checkpoint", str(checkpoint), "--out", str(out), "--mode", "streaming", "--window", "3",
            "--window-stride", "2", "--start", "1", "--stride", "2", "--max-res", "32", "--iters", "1",
            "--no-progress"]
    meta = run(argv)
    assert meta["input"]["processed_size"] == [19, 32] and meta["input"]["size"] == [H, W]
    assert _numbers(out / "disparity") == [0, 2, 4, 6]  # source frames 1, 3, 5, 7 numbered from --start
    assert [f["source_index"] for f in meta["frames"]] == [1, 3, 5, 7]
    for i in (0, 2, 4, 6):
        assert np.load(out / "disparity" / f"{i:06d}.npy").shape == (H, W)
    assert _mp4_frames(out / "disparity.mp4") == 4


def test_streaming_folder_equals_streaming_inference(tmp_path, checkpoint, video):
    left, right = video
    out = tmp_path / "out"
    run(["--left", str(_folder(tmp_path / "L", left[:4])), "--right", str(_folder(tmp_path / "R", right[:4])),
         "--checkpoint", str(checkpoint), "--out", str(out), "--mode", "streaming", "--window", "3",
         "--window-stride", "2", "--iters", "1", "--no-progress", "--no-video"])
    got = np.stack([np.load(out / "disparity" / f"{i:06d}.npy") for i in range(4)])
    from ppmstereo.model_loading import build_model_from_checkpoint

    model, _ = build_model_from_checkpoint(checkpoint)
    ref = streaming_inference(model, _tensor(left[:4]), _tensor(right[:4]), kernel_size=3, stride=2, iters=1)
    np.testing.assert_allclose(got, ref[:, 0].numpy(), atol=1e-5)
    assert not (out / "disparity.mp4").exists()


def test_side_by_side_depth_and_point_clouds(tmp_path, checkpoint, video):
    left, right = video
    sbs = _mp4(tmp_path / "sbs.mp4", np.concatenate([left[:4], right[:4]], axis=2))
    calib = tmp_path / "calib.json"
    calib.write_text(json.dumps({"fx": 50.0, "fy": 50.0, "cx": 20.0, "cy": 12.0, "baseline": 0.2, "doffs": 0.3}))
    out = tmp_path / "out"
    run(["--sbs", str(sbs), "--checkpoint", str(checkpoint), "--out", str(out), "--window", "4", "--iters", "1",
         "--calib", str(calib), "--save-ply", "--max-depth", "40", "--min-confidence", "0.5", "--disp-format", "pfm",
         "--no-progress"])
    from ppmstereo.data.io import read_pfm

    meta = json.loads((out / "meta.json").read_text())
    has_conf = meta["confidence"]  # the model's confidence head, when its output carries the map
    assert _numbers(out / "confidence") == ([0, 1, 2, 3] if has_conf else [])

    assert _numbers(out / "disparity", ".pfm") == [0, 1, 2, 3]
    for i in range(4):
        d = read_pfm(out / "disparity" / f"{i:06d}.pfm")
        depth = np.load(out / "depth" / f"{i:06d}.npy")
        assert d.shape == depth.shape == (H, W)
        ok = d + 0.3 > 0
        np.testing.assert_allclose(depth[ok], 50.0 * 0.2 / (d[ok] + 0.3), rtol=1e-5)
        assert np.isnan(depth[~ok]).all()
        points, colors = read_ply(out / "cloud" / f"{i:06d}.ply")
        valid = np.isfinite(depth) & (depth > 0) & (depth <= 40)
        if has_conf:
            conf = np.load(out / "confidence" / f"{i:06d}.npy")
            assert conf.shape == (H, W) and 0 <= conf.min() and conf.max() <= 1
            valid &= conf >= 0.5
        assert len(points) == valid.sum() == len(colors)
        np.testing.assert_allclose(points[:, 2], depth[valid], rtol=1e-6)


def test_no_arguments_runs_the_newest_checkpoint_on_a_synthetic_clip(tmp_path, checkpoint, monkeypatch, capsys):
    monkeypatch.chdir(checkpoint.parents[3])  # holds runs/tiny/checkpoints/last.pt
    meta = run(["--synthetic-frames", "3", "--iters", "1", "--max-res", "64", "--no-progress"])
    assert meta["checkpoint"] == str(Path("runs/tiny/checkpoints/last.pt")) and len(meta["frames"]) == 3
    assert Path("runs/demo/synthetic/disparity/000002.npy").is_file() and "synthetic_epe_px" in meta
    err = capsys.readouterr().err
    assert sum("trained only on the synthetic data" in line for line in err.splitlines()) == 1


def _one_line_error(argv, capsys) -> str:
    with pytest.raises(SystemExit) as exc:
        run_cli(lambda: run(argv))
    assert exc.value.code == 2
    err = [line for line in capsys.readouterr().err.splitlines() if line.startswith("error:")]
    assert len(err) == 1
    return err[0]


def test_bad_inputs_are_one_line_errors(tmp_path, checkpoint, video, capsys):
    left, right = video
    ck = ["--checkpoint", str(checkpoint), "--out", str(tmp_path / "out"), "--iters", "1", "--no-progress"]
    lf = str(_folder(tmp_path / "L", left))
    narrow = str(_folder(tmp_path / "narrow", right[:, :, :32]))
    short = str(_folder(tmp_path / "short", right[:5]))
    assert "differ in size" in _one_line_error(["--left", lf, "--right", narrow, *ck], capsys)
    assert "differ in frame count" in _one_line_error(["--left", lf, "--right", short, *ck], capsys)
    assert "not found" in _one_line_error(["--left", lf, "--right", str(tmp_path / "none"), *ck], capsys)
    (tmp_path / "junk.mp4").write_bytes(b"junk" * 50)
    assert "cannot open video" in _one_line_error(["--sbs", str(tmp_path / "junk.mp4"), *ck], capsys)
    assert "go together" in _one_line_error(["--left", lf, *ck], capsys)
    bad = _folder(tmp_path / "bad", right[:3])
    (bad / "0001.png").write_bytes(b"not a png")
    good = str(_folder(tmp_path / "good", left[:3]))
    assert "0001.png" in _one_line_error(["--left", good, "--right", str(bad), *ck], capsys)


def test_own_frames_need_a_checkpoint(tmp_path):
    """The newest run is the default for the built-in clip only: a user's frames name their weights."""
    import cv2

    from ppmstereo.demo.errors import DemoError

    for view in ("l", "r"):
        (tmp_path / view).mkdir()
        for i in range(2):
            cv2.imwrite(str(tmp_path / view / f"{i:04d}.png"), np.zeros((16, 24, 3), np.uint8))
    with pytest.raises(DemoError, match="--checkpoint PATH is required for your own frames or video"):
        run(["--left", str(tmp_path / "l"), "--right", str(tmp_path / "r"), "--runs-dir", str(tmp_path),
             "--no-progress"])
