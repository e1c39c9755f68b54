"""SIGKILL during training, rerun the same command: the final weights match an uninterrupted run.

Both runs go through ``train.py`` in subprocesses with identical environments, bit for bit, at
2 threads (this machine's default): with more than one thread the backward of the memory
read-out's frame gather (``index_put_`` with accumulation) adds with parallel atomics unless
deterministic algorithms are on, and the weights then differ by ~1e-4 after a few steps. The
clip shape is chosen so that this op runs in parallel (one clip of 3 frames per step: >= 32768
accumulated elements at 1/4 scale, and the two threads' chunks pick the same frames); at one
thread, or with batches whose chunks fall on different clips, it would pass either way.
"""

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import torch

from ppmstereo.checkpoint import load_checkpoint

REPO = Path(__file__).resolve().parents[1]
STEPS = 8
ARGS = [
    "data.synthetic.height=32",
    "data.synthetic.width=64",
    "data.synthetic.num_frames=3",
    "data.synthetic.num_train=5",  # 5 clips, batch 1: the run crosses an epoch boundary
    "model.train_iters=2",
    "train.batch_size=1",
    f"train.steps={STEPS}",
    "train.save_every=2",
    "train.keep_last=1",
    "train.val_every=-1",
    "train.log_every=1",
    "train.image_every=0",
    "train.device=cpu",
    "train.ema_decay=0.5",  # the weight average resumes too (tests/test_weight_average.py: the rest)
]


THREADS = "2"


def _env() -> dict:
    return {**os.environ, "OMP_NUM_THREADS": THREADS, "MKL_NUM_THREADS": THREADS}


def _command(run_dir: Path, name: str) -> list[str]:
    return [sys.executable, str(REPO / "train.py"), *ARGS, f"run.dir={run_dir}", f"run.name={name}"]


def _run(cmd: list[str]) -> None:
    done = subprocess.run(cmd, env=_env(), capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr[-3000:]


@pytest.fixture(scope="module")
def straight(tmp_path_factory) -> dict:
    """An uninterrupted run's final checkpoint."""
    root = tmp_path_factory.mktemp("straight")
    _run(_command(root, "straight"))
    return load_checkpoint(root / "straight" / "checkpoints" / "last.pt")


def _assert_same_run(a: dict, b: dict) -> None:
    assert a["step"] == b["step"] == STEPS
    assert a["data_position"] == b["data_position"]
    assert a["model"].keys() == b["model"].keys()
    differ = [k for k in a["model"] if not torch.equal(a["model"][k], b["model"][k])]
    assert not differ, f"weights differ after resume: {differ[:5]}"
    for state_a, state_b in zip(a["optimizer"]["state"].values(), b["optimizer"]["state"].values()):
        assert all(torch.equal(state_a[k], state_b[k]) for k in state_a)
    avg_a, avg_b = a["weight_average"], b["weight_average"]
    assert avg_a["updates"] == avg_b["updates"] == STEPS
    differ = [k for k in avg_a["weights"] if not torch.equal(avg_a["weights"][k], avg_b["weights"][k])]
    assert not differ, f"weight averages differ after resume: {differ[:5]}"


def test_sigterm_saves_at_the_next_step_and_resumes_bit_identical(tmp_path, straight):
    """A preempted job (SIGTERM, as SLURM sends before a requeue) saves last.pt and exits 0."""
    cmd = _command(tmp_path, "stopped") + ["train.save_every=100"]  # no periodic save to fall back on
    proc = subprocess.Popen(cmd, env=_env(), stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    log = tmp_path / "stopped" / "train.log"
    deadline = time.monotonic() + 240
    while proc.poll() is None and time.monotonic() < deadline:
        if log.exists() and "step 3/" in log.read_text():
            break
        time.sleep(0.01)
    proc.send_signal(signal.SIGTERM)
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 0, err[-3000:]
    stopped = load_checkpoint(tmp_path / "stopped" / "checkpoints" / "last.pt")
    assert 3 <= stopped["step"] < STEPS, "the run ended before the signal"
    assert f"stopped by SIGTERM at step {stopped['step']}" in log.read_text()
    _run(cmd)
    _assert_same_run(straight, load_checkpoint(tmp_path / "stopped" / "checkpoints" / "last.pt"))


def test_sigkill_and_resume_is_bit_identical(tmp_path, straight):
    cmd = _command(tmp_path, "killed")
    proc = subprocess.Popen(cmd, env=_env(), stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    first = tmp_path / "killed" / "checkpoints" / "last.pt"
    deadline = time.monotonic() + 240
    while not first.exists() and proc.poll() is None and time.monotonic() < deadline:
        time.sleep(0.01)
    proc.send_signal(signal.SIGKILL)
    proc.wait(timeout=60)
    assert proc.returncode == -signal.SIGKILL, "the run ended before it could be killed"
    killed_at = load_checkpoint(tmp_path / "killed" / "checkpoints" / "last.pt")["step"]
    assert killed_at < STEPS

    _run(cmd)  # the same command again: resumes from last.pt
    log = (tmp_path / "killed" / "train.log").read_text()
    assert "resumed from" in log and f"at step {killed_at}" in log

    _assert_same_run(straight, load_checkpoint(tmp_path / "killed" / "checkpoints" / "last.pt"))
