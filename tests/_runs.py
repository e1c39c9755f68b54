"""Tiny training runs in subprocesses (train.py, torchrun), shared by the stop and Slurm tests."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from pathlib import Path
from typing import Optional

import torch

from ppmstereo.checkpoint import load_checkpoint

REPO = Path(__file__).resolve().parents[1]
# 2 gloo ranks of the embedded default at a tiny size (about 3 steps a second on 2 cores)
TINY = [
    "data.synthetic.height=32", "data.synthetic.width=64", "data.synthetic.num_frames=3",
    "data.synthetic.num_train=5", "model.train_iters=2", "train.batch_size=1",
    "train.save_every=1000", "train.keep_last=1", "train.val_every=-1", "train.log_every=1",
    "train.image_every=0", "train.device=cpu", "train.ddp_backend=gloo",
]
STOP_SIGNALS = "SIGTERM,SIGINT,SIGHUP,SIGQUIT,SIGUSR1"


def env(threads: str = "1") -> dict:
    """The environment of every run: fixed threads, no torchrun variables inherited."""
    out = {**os.environ, "OMP_NUM_THREADS": threads, "MKL_NUM_THREADS": threads}
    for key in ("RANK", "WORLD_SIZE", "LOCAL_RANK", "MASTER_ADDR", "MASTER_PORT", "SLURM_JOB_ID",
                "SLURM_RESTART_COUNT"):
        out.pop(key, None)
    return out


def torchrun(args: list[str], nproc: int = 2, handle_usr1: bool = True) -> list[str]:
    """``torchrun --standalone`` on train.py, told to handle SIGUSR1 as the job scripts do."""
    extra = ["--signals-to-handle", STOP_SIGNALS] if handle_usr1 else []
    return [sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc_per_node", str(nproc),
            *extra, str(REPO / "train.py"), *args]


def status(run_dir: Path) -> Optional[dict]:
    path = run_dir / "status.json"
    return json.loads(path.read_text()) if path.exists() else None


def wait_for_step(proc: subprocess.Popen, run_dir: Path, step: int, timeout: float = 240) -> None:
    """Until the run logs ``step`` (and says it is running), or fail with what it printed."""
    log = run_dir / "train.log"
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline and proc.poll() is None:
        if (status(run_dir) or {}).get("state") == "running" and log.exists() and f"step {step}/" in log.read_text():
            return
        time.sleep(0.05)
    proc.kill()
    raise AssertionError(f"the run did not reach step {step}: {proc.communicate()[1][-3000:]}")


def steps_per_second(run_dir: Path, world: int = 2, batch: int = 1) -> float:
    """From the last ``clips_per_s`` the run logged."""
    lines = [line for line in (run_dir / "train.log").read_text().splitlines() if "clips_per_s=" in line]
    return float(lines[-1].split("clips_per_s=")[1].split()[0]) / (world * batch)


def assert_same_weights(a: Path, b: Path) -> None:
    """Two runs' ``last.pt``: same step, data position, weights and optimizer state, bit for bit."""
    first, second = load_checkpoint(a), load_checkpoint(b)
    assert first["step"] == second["step"] and first["data_position"] == second["data_position"]
    differ = [k for k in first["model"] if not torch.equal(first["model"][k], second["model"][k])]
    assert not differ, f"weights differ: {differ[:5]}"
    for sa, sb in zip(first["optimizer"]["state"].values(), second["optimizer"]["state"].values()):
        assert all(torch.equal(sa[k], sb[k]) for k in sa)
