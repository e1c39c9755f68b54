"""Training logs the memory diagnostics per scale at the log cadence, and computes them only then."""

from pathlib import Path

import ppmstereo.memory.stats as memory_stats
from ppmstereo.config import load_config
from ppmstereo.training import run_training

CONFIG = str(Path(__file__).resolve().parents[1] / "configs" / "train" / "synthetic.yaml")
TINY = [
    "data.synthetic.height=32", "data.synthetic.width=64", "data.synthetic.num_frames=2",
    "data.synthetic.num_train=6", "data.synthetic.num_val=1", "data.synthetic.eval_frames=3",
    "model.train_iters=2", "model.test_iters=2", "train.batch_size=1", "train.val_every=-1",
    "train.image_every=0", "train.save_every=0",
]


def test_memory_scalars_at_log_steps_only(tmp_path, monkeypatch):
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    calls = []
    real = memory_stats.attention_probe

    def counting(*args, **kwargs):
        calls.append(1)
        return real(*args, **kwargs)

    monkeypatch.setattr("ppmstereo.memory.readout.attention_probe", counting)
    cfg = load_config(CONFIG, [*TINY, f"run.dir={tmp_path}", "run.name=m", "train.steps=3", "train.log_every=2"])
    run_dir = run_training(cfg)
    # train_iters=2: one read-out at 1/16, one at 1/8, two at 1/4 -> 4 per logged step (2 and 3)
    assert len(calls) == 8
    events = EventAccumulator(str(run_dir / "tb"))
    events.Reload()
    tags = set(events.Tags()["scalars"])
    for scale in ("1_16", "1_8", "1_4"):
        assert {f"memory/{scale}/{k}" for k in ("alpha", "entropy", "share", "self_mass")} <= tags
    assert [e.step for e in events.Scalars("memory/1_4/alpha")] == [2, 3]
    assert "memory 1/16: a=" in (run_dir / "train.log").read_text()


def test_no_memory_no_scalars(tmp_path):
    cfg = load_config(CONFIG, [*TINY, f"run.dir={tmp_path}", "run.name=n", "train.steps=1",
                               "model.memory.policy=none"])
    run_dir = run_training(cfg)
    assert " memory " not in (run_dir / "train.log").read_text()
