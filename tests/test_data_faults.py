"""``data.on_error``: a corrupt file stops training by default; ``replace`` swaps the sample
deterministically, flags it, counts it, and stops above the set rate."""

from pathlib import Path

import pytest

from ppmstereo.config import load_config
from ppmstereo.data import build_dataset
from ppmstereo.data.errors import CorruptFileError
from ppmstereo.data.faults import TooManyBadSamples, load_or_replace, replacement_index
from ppmstereo.training import loop
from ppmstereo.training.seeded_dataset import SeededDataset
import numpy as np

from ppmstereo.data import io

ROOT = Path(__file__).resolve().parents[1]


def _truncate(path: Path) -> None:
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2])


def _sequence(root: Path, subset: str, rel: str, n: int) -> None:
    """A SceneFlow sequence of 32 x 64 frames (the model's smallest size) in the real formats."""
    rng = np.random.default_rng(len(rel))
    for t in range(n):
        for cam in ("left", "right"):
            image = rng.integers(0, 255, (32, 64, 3), dtype=np.uint8)
            io.write_image(root / subset / "frames_cleanpass" / rel / cam / f"{t + 6:04d}.png", image)
        io.write_pfm(root / subset / "disparity" / rel / "left" / f"{t + 6:04d}.pfm", np.full((32, 64), 3.0, np.float32))


def _tree(tmp_path: Path) -> Path:
    root = tmp_path / "sf"
    _sequence(root, "FlyingThings3D", "TRAIN/A/0000", 6)
    _sequence(root, "Monkaa", "a_rain_of_stones_x2", 3)
    _sequence(root, "Driving", "15mm_focallength/scene_forwards/fast", 3)
    _truncate(root / "Monkaa" / "frames_cleanpass" / "a_rain_of_stones_x2" / "right" / "0007.png")
    return root


def _config(tmp_path: Path, *overrides: str):
    (tmp_path / "c.yaml").write_text(
        "base: [" + str(ROOT / "configs" / "train" / "synthetic.yaml") + "]\n"
        "data:\n  train:\n    - {name: sceneflow, split: train, sample_len: 2}\n"
        f"  roots: {{sceneflow: {_tree(tmp_path)}}}\n"
    )
    return load_config(str(tmp_path / "c.yaml"), [
        "model.train_iters=2", "train.batch_size=1", "train.val_every=-1", "train.log_every=1",
        "train.image_every=0", f"run.dir={tmp_path}", "run.name=f", *overrides])


def test_replacement_is_deterministic_and_never_itself():
    picks = [replacement_index(0, 3, 5, a, 10) for a in range(1, 50)]
    assert picks == [replacement_index(0, 3, 5, a, 10) for a in range(1, 50)]
    assert 5 not in picks and all(0 <= p < 10 for p in picks)


def test_load_or_replace_flags_and_gives_up():
    def load(i):
        if i % 2:
            raise CorruptFileError(f"bad {i}")
        return {"meta": {"i": i}}

    sample = load_or_replace(load, 3, 10, seed=0, epoch=0, on_error="replace")
    assert sample["meta"]["replaced"]["index"] == 3 and sample["meta"]["replaced"]["by"] % 2 == 0
    assert "bad 3" in sample["meta"]["replaced"]["error"] and sample["meta"]["i"] % 2 == 0
    with pytest.raises(CorruptFileError, match="bad 3"):
        load_or_replace(load, 3, 10, seed=0, epoch=0, on_error="raise")
    with pytest.raises(TooManyBadSamples):
        load_or_replace(lambda i: load(1), 3, 10, seed=0, epoch=0, on_error="replace")


def test_seeded_dataset_replaces_a_truncated_png_the_same_way_twice(tmp_path):
    cfg = _config(tmp_path, "data.on_error=replace")
    inner = build_dataset(cfg.data, "train")
    bad = [i for i in range(len(inner)) if any("Monkaa" in str(p) for p in _paths(inner, i))]
    ds = SeededDataset(inner, seed=0, on_error="replace")
    first, again = ds[bad[0]], ds[bad[0]]
    assert first["meta"]["replaced"]["index"] == bad[0] and "0007.png" in first["meta"]["replaced"]["error"]
    assert first["meta"]["replaced"] == again["meta"]["replaced"]
    assert (first["left"] == again["left"]).all()
    with pytest.raises(CorruptFileError, match="0007.png"):
        SeededDataset(inner, seed=0)[bad[0]]


def _paths(dataset, index):
    part = dataset.datasets[0]
    clip = part.clips[index]
    return [*clip.left, *clip.right]


def test_training_counts_replacements_and_stops_above_the_rate(tmp_path, monkeypatch):
    with pytest.raises(CorruptFileError, match="0007.png"):  # the default: the run stops, naming the file
        loop.run_training(_config(tmp_path, "train.steps=12", "run.name=strict"))
    loop.run_training(_config(tmp_path, "train.steps=12", "data.on_error=replace"))
    log = (tmp_path / "f" / "train.log").read_text()
    assert "replaced by" in log and "0007.png" in log
    monkeypatch.setattr(loop, "REPLACED_GRACE", 0)
    with pytest.raises(TooManyBadSamples, match="max_replaced_fraction"):
        loop.run_training(_config(tmp_path, "train.steps=12", "data.on_error=replace", "run.name=g"))
