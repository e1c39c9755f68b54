"""End-to-end training on the real tiny model and synthetic data, in-process.

Two steps, the run directory's paper trail, save -> resume continuing the step counter and
optimizer state, rebuilding the model from a checkpoint, non-finite loss skip and stop, and
fine-tuning init with missing keys.
"""

from pathlib import Path

import pytest
import torch

import ppmstereo.losses
from ppmstereo.config import load_config
from ppmstereo.training import run_training
from ppmstereo.model_loading import build_model_from_checkpoint
from ppmstereo.checkpoint import CheckpointError, load_checkpoint, save_checkpoint
from ppmstereo.training.loop import TrainingDiverged

CONFIG = str(Path(__file__).resolve().parents[1] / "configs" / "train" / "synthetic.yaml")

# Tiny sizes so every run takes a few seconds on one CPU core.
TINY = [
    "data.synthetic.height=32",
    "data.synthetic.width=64",
    "data.synthetic.num_frames=2",
    "data.synthetic.num_train=6",
    "data.synthetic.num_val=1",
    "data.synthetic.eval_frames=3",
    "model.train_iters=2",
    "model.test_iters=2",
    "train.batch_size=1",
    "train.val_every=-1",
    "train.log_every=1",
    "train.image_every=1",
]


def _cfg(tmp_path: Path, *overrides: str):
    return load_config(CONFIG, [*TINY, f"run.dir={tmp_path}", *overrides])


def _tensorboard_tags(log_dir: Path) -> dict:
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    events = EventAccumulator(str(log_dir))
    events.Reload()
    return events.Tags()


def _adam_steps(payload: dict) -> set[int]:
    return {int(s["step"]) for s in payload["optimizer"]["state"].values()}


def test_two_steps_then_resume_continues(tmp_path):
    cfg = _cfg(tmp_path, "run.name=r", "train.steps=2", "train.save_every=2")
    run_dir = run_training(cfg, ["python", "train.py", "train.steps=2"])
    assert run_dir == tmp_path / "r"
    for name in ("config.yaml", "command.txt", "train.log", "checkpoints/last.pt",
                 "checkpoints/step_000002.pt"):
        assert (run_dir / name).is_file(), name
    tags = _tensorboard_tags(run_dir / "tb")
    assert {"train/loss", "train/epe", "train/bad_1px", "train/bad_3px", "train/lr",
            "train/clips_per_s"} <= set(tags["scalars"])
    assert {"train/left", "train/ground_truth", "train/prediction", "train/confidence"} <= set(
        tags["images"]
    )
    assert load_config(str(run_dir / "config.yaml")).train.steps == 2
    first = load_checkpoint(run_dir / "checkpoints" / "last.pt")
    assert first["step"] == 2 and _adam_steps(first) == {2}
    assert first["data_position"] == {"epoch": 0, "index": 2}

    # The same run dir with more steps resumes from last.pt (not from scratch).
    run_training(_cfg(tmp_path, "run.name=r", "train.steps=3", "train.save_every=2"), None)
    second = load_checkpoint(run_dir / "checkpoints" / "last.pt")
    assert second["step"] == 3 and _adam_steps(second) == {3}
    assert second["scheduler"]["last_epoch"] == 3
    log = (run_dir / "train.log").read_text()
    assert "resumed from" in log and "at step 2" in log
    assert len((run_dir / "command.txt").read_text().splitlines()) == 2
    changed = any(not torch.equal(first["model"][k], second["model"][k]) for k in first["model"])
    assert changed, "the resumed step did not update the weights"

    model, stored = build_model_from_checkpoint(run_dir / "checkpoints" / "last.pt")
    assert stored.train.steps == 3 and not model.training
    assert all(torch.equal(v, second["model"][k]) for k, v in model.state_dict().items())


def test_validation_runs_and_logs(tmp_path):
    cfg = _cfg(tmp_path, "run.name=v", "train.steps=1", "train.val_every=0",
               "train.val_max_sequences=1")
    run_dir = run_training(cfg)
    log = (run_dir / "train.log").read_text()
    assert "validation at step 1" in log and "disp_epe_mean=" in log


def _nan_on_steps(monkeypatch, bad_calls: set[int]) -> None:
    """Make the loss NaN on the given (1-based) calls of the loss function."""
    real_build = ppmstereo.losses.build_loss

    def build(cfg):
        loss_fn, calls = real_build(cfg), [0]

        def patched(*args, **kwargs):
            calls[0] += 1
            loss, metrics = loss_fn(*args, **kwargs)
            return (loss * float("nan"), metrics) if calls[0] in bad_calls else (loss, metrics)

        return patched

    monkeypatch.setattr(ppmstereo.losses, "build_loss", build)


def test_nonfinite_loss_is_skipped_and_counted(tmp_path, monkeypatch):
    _nan_on_steps(monkeypatch, {2})
    run_dir = run_training(_cfg(tmp_path, "run.name=n", "train.steps=3"))
    payload = load_checkpoint(run_dir / "checkpoints" / "last.pt")
    assert payload["nonfinite_total"] == 1 and payload["nonfinite_streak"] == 0
    assert _adam_steps(payload) == {2}  # 3 steps, one skipped: two optimizer updates
    assert "step 2: non-finite loss, update skipped" in (run_dir / "train.log").read_text()


def test_nonfinite_streak_stops_the_run(tmp_path, monkeypatch):
    _nan_on_steps(monkeypatch, {1, 2, 3, 4})
    cfg = _cfg(tmp_path, "run.name=s", "train.steps=5", "train.max_nonfinite=2")
    with pytest.raises(TrainingDiverged, match="after 2 non-finite steps in a row"):
        run_training(cfg)


def test_init_weights_missing_keys_fail_unless_allowed(tmp_path):
    src_dir = run_training(_cfg(tmp_path, "run.name=src", "train.steps=1"))
    state = load_checkpoint(src_dir / "checkpoints" / "last.pt")["model"]
    dropped = sorted(state)[0]
    partial = {k: v for k, v in state.items() if k != dropped}
    save_checkpoint(tmp_path / "partial.pt", {"model": partial})

    init = f"train.init_weights={tmp_path / 'partial.pt'}"
    with pytest.raises(CheckpointError, match=f"missing .*{dropped}"):
        run_training(_cfg(tmp_path, "run.name=ft1", "train.steps=1", init))
    run_dir = run_training(
        _cfg(tmp_path, "run.name=ft2", "train.steps=1", init, "train.allow_missing_keys=true")
    )
    log = (run_dir / "train.log").read_text()
    assert "initialised weights from" in log and dropped in log
