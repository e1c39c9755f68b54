"""A changed option does not silently continue another experiment's run."""

import subprocess
import sys
from pathlib import Path

import pytest
from omegaconf import OmegaConf

from ppmstereo.config import load_config
from ppmstereo.training.resume_check import RESUMABLE_CHANGES, ResumeMismatch, check_resume, config_changes

REPO = Path(__file__).resolve().parents[1]
ARGS = [
    "data.synthetic.height=32", "data.synthetic.width=64", "data.synthetic.num_frames=2",
    "data.synthetic.num_train=2", "model.train_iters=1", "train.batch_size=1", "train.steps=2",
    "train.val_every=-1", "train.log_every=1", "train.image_every=0", "train.device=cpu",
]


def _train(tmp_path: Path, *extra: str) -> subprocess.CompletedProcess:
    cmd = [sys.executable, str(REPO / "train.py"), *ARGS, f"run.dir={tmp_path}", "run.name=r", *extra]
    return subprocess.run(cmd, capture_output=True, text=True, timeout=300)


def _files(run: Path) -> dict[str, bytes]:
    return {name: (run / name).read_bytes() for name in ("checkpoints/last.pt", "config.yaml", "command.txt")}


@pytest.fixture(scope="module")
def trained(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("resume")
    done = _train(root)
    assert done.returncode == 0, done.stderr[-3000:]
    return root


def test_changed_experiment_refuses_and_touches_nothing(trained, tmp_path):
    run = tmp_path / "r"
    subprocess.run(["cp", "-a", str(trained / "r"), str(run)], check=True)
    before = _files(run)
    done = _train(tmp_path, "model.memory.k=3", "train.lr=0.001")
    assert done.returncode == 2
    lines = done.stderr.strip().splitlines()
    assert len(lines) == 1, done.stderr
    assert "model.memory.k: 5 -> 3" in lines[0] and "train.lr: 0.002 -> 0.001" in lines[0]
    assert "train.resume_mismatch=allow" in lines[0] and "run.name" in lines[0]
    assert _files(run) == before


def test_allow_continues_and_logs_the_keys(trained, tmp_path):
    run = tmp_path / "r"
    subprocess.run(["cp", "-a", str(trained / "r"), str(run)], check=True)
    done = _train(tmp_path, "train.lr=0.001", "train.steps=3", "train.resume_mismatch=allow")
    assert done.returncode == 0, done.stderr[-3000:]
    log = (run / "train.log").read_text()
    assert "resuming with a changed config (train.resume_mismatch=allow): train.lr: 0.002 -> 0.001" in log
    assert "train.steps: 2 -> 3" in log and "resumed from" in log and "step 3/3" in log


def test_unchanged_command_and_resumable_changes_resume(trained, tmp_path):
    run = tmp_path / "r"
    subprocess.run(["cp", "-a", str(trained / "r"), str(run)], check=True)
    done = _train(tmp_path, "train.steps=3", "train.log_every=2", "model.test_iters=3", "eval.iters=7",
                  f"data.roots.sintel={tmp_path}")
    assert done.returncode == 0, done.stderr[-3000:]
    log = (run / "train.log").read_text()
    assert "resumed from" in log and "step 3/3" in log
    assert _train(tmp_path, "train.steps=3", "train.log_every=2", "model.test_iters=3", "eval.iters=7",
                  f"data.roots.sintel={tmp_path}").returncode == 0  # the same command again: complete


def test_defaults_fill_keys_the_stored_config_lacks():
    """A key added to the schema after the checkpoint was written is not a change."""
    now = load_config(None, ["train.steps=10"])
    stored = OmegaConf.to_container(now)
    del stored["train"]["resume_mismatch"], stored["model"]["memory"]["k"]
    assert config_changes(stored, now, 1, 1).refused == []
    stored["model"]["memory"]["k"] = 3  # not the default: a change
    assert config_changes(stored, now, 1, 1).refused == [("model.memory.k", 3, 5)]


def test_global_batch_may_not_change_but_its_split_may():
    stored = OmegaConf.to_container(load_config(None, ["train.batch_size=2"]))
    same = config_changes(stored, load_config(None, ["train.batch_size=4"]), stored_world=8, world_size=4)
    assert same.refused == [] and same.allowed == [("train.batch_size", 2, 4)]
    fewer = config_changes(stored, load_config(None, ["train.batch_size=2"]), stored_world=8, world_size=4)
    assert fewer.refused == [("global batch (train.batch_size x processes x train.accumulate_steps)", 16, 8)]
    with pytest.raises(ResumeMismatch, match=r"global batch .*: 16 -> 8"):
        check_resume(stored, load_config(None, ["train.batch_size=2"]), 8, 4, Path("runs/x"))


def test_every_allow_list_entry_names_a_key():
    from fnmatch import fnmatchcase

    keys = [k for k in _leaf_keys(OmegaConf.to_container(load_config(None, [])))]
    for pattern in RESUMABLE_CHANGES:
        assert any(fnmatchcase(k, pattern) for k in keys), pattern


def _leaf_keys(tree, prefix=""):
    if isinstance(tree, dict):
        for key, value in tree.items():
            yield from _leaf_keys(value, f"{prefix}{key}.")
    else:
        yield prefix[:-1]
