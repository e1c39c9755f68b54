"""The worked examples of docs/architecture.md: a policy and a dataset, each one file under
``examples/``, imported as a user would, and a tiny config trains one step with each."""

import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from ppmstereo.checkpoint import load_checkpoint
from ppmstereo.config import load_config
from ppmstereo.data import io
from ppmstereo.memory.base import Selection

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "examples"))
import folder_dataset  # noqa: E402  (registers "stereo_folders")
import lru_policy  # noqa: E402  (registers "lru")

TINY = ["data.synthetic.height=32", "data.synthetic.width=64", "data.synthetic.num_frames=3",
        "data.synthetic.num_train=4", "model.train_iters=2", "train.steps=1", "train.batch_size=1",
        "train.val_every=-1", "train.image_every=0", "train.log_every=1", "train.device=cpu"]


def _train_one_step(tmp_path: Path, overrides: list) -> dict:
    from ppmstereo.training import run_training

    cfg = load_config(str(ROOT / "configs" / "train" / "synthetic.yaml"),
                      [*TINY, f"run.dir={tmp_path / 'runs'}", "run.name=example", *overrides])
    run_dir = run_training(cfg, command=["test_examples"])
    ckpt = load_checkpoint(Path(run_dir) / "checkpoints" / "last.pt")
    assert ckpt["step"] == 1
    return ckpt


def test_the_lru_policy_evicts_the_least_recently_read_frame():
    sel = lru_policy.LRUSelector(2, protect_first=False)
    # frame 1 read last at query 9, frame 2 at query 0, frames 0 and 3 never
    extra = {"last_read": torch.tensor([[-1.0, 9.0, 0.0, -1.0]])}
    indices, valid = sel.replay(1, 4, extra, training=True)
    assert sorted(indices[0, 3].tolist()) == [1, 3] and valid[0, 1:].all()  # latest would read 2 and 3
    new = sel.observe(Selection(indices=indices, valid=valid), None, sel.init_extra(1, 4, torch.device("cpu")))
    assert new["last_read"].tolist() == [[1.0, 3.0, 2.0, 3.0]]


def test_a_tiny_run_trains_a_step_with_the_lru_policy(tmp_path):
    ckpt = _train_one_step(tmp_path, ["model.memory.policy=lru", "model.memory.k=2",
                                      "model.memory.options.lru.protect_first=false"])
    memory = ckpt["config"]["model"]["memory"]
    assert memory["policy"] == "lru" and memory["options"]["lru"] == {"protect_first": False}
    assert all(torch.isfinite(v).all() for v in ckpt["model"].values() if v.is_floating_point())


def _write_folder_tree(root: Path, frames: int = 4, h: int = 32, w: int = 64) -> None:
    rng = np.random.default_rng(0)
    for view in ("left", "right", "disparity"):
        (root / "seq_a" / view).mkdir(parents=True)
    for i in range(frames):
        left = rng.integers(0, 255, (h, w, 3), dtype=np.uint8)
        io.write_image(root / "seq_a" / "left" / f"{i:06d}.png", left)
        io.write_image(root / "seq_a" / "right" / f"{i:06d}.png", np.roll(left, -2, axis=1))
        disparity = np.full((h, w), 2.0, np.float32)
        disparity[0, 0] = np.inf  # an invalid pixel
        io.write_pfm(root / "seq_a" / "disparity" / f"{i:06d}.pfm", disparity)


def test_the_folder_dataset_reads_its_tree_and_refuses_a_gap(tmp_path):
    _write_folder_tree(tmp_path)
    ds = folder_dataset.StereoFolders(tmp_path, split="train", sample_len=3)
    assert len(ds) == 2  # every start frame in training
    sample = ds[0]
    assert sample["disparity"].shape == (3, 1, 32, 64) and not sample["valid"][0, 0, 0, 0]
    (tmp_path / "seq_a" / "disparity" / "000002.pfm").unlink()
    with pytest.raises(Exception, match="000002.pfm"):
        folder_dataset.StereoFolders(tmp_path, split="train", sample_len=3)


def test_a_tiny_run_trains_a_step_on_the_folder_dataset(tmp_path):
    _write_folder_tree(tmp_path / "data")
    ckpt = _train_one_step(tmp_path, [f"data.roots.stereo_folders={tmp_path / 'data'}",
                                      "data.train=[{name: stereo_folders, split: train, sample_len: 3}]"])
    assert ckpt["config"]["data"]["train"][0]["name"] == "stereo_folders"
