"""``<run dir>/status.json``: what a batch script needs to know about a run after it ends.

torchrun exits 1 both when a worker fails and after a stop signal it handled itself, so a job
script cannot tell "stopped, resumable" from "crashed" by the exit code (docs/cluster.md). Rank
0 writes this small file instead, atomically, at each change of state:

    running    every rank has its stop-signal handlers installed (a stop forwarded now is caught)
    stopped    a stop signal ended the run at a step boundary, ``last.pt`` holds that step
    finished   ``train.steps`` reached, the final checkpoint written
    failed     an exception ended the run (``error`` says which)

``step`` is the step ``last.pt`` holds (what a resume starts from); ``job_id`` and ``restart`` are
SLURM's ``SLURM_JOB_ID`` and ``SLURM_RESTART_COUNT`` (None and 0 outside SLURM), so a job script can
tell a file written by its own launch from one left by the previous job of the same id.
This module imports nothing of ours and no torch, so a job script can poll it cheaply.
"""

from __future__ import annotations

import json
import os
import sys
import tempfile
import time
from pathlib import Path
from typing import Any, Optional

STATUS_FILE = "status.json"
STATES = ("running", "stopped", "finished", "failed")


def launch_identity() -> dict[str, Any]:
    """The SLURM job id and restart count of this process (``None``, 0 outside SLURM)."""
    return {
        "job_id": os.environ.get("SLURM_JOB_ID"),
        "restart": int(os.environ.get("SLURM_RESTART_COUNT", "0") or 0),
    }


def write_status(run_dir: Path, state: str, step: int, steps: int, **extra: Any) -> Path:
    """Replace ``run_dir/status.json`` atomically (rank 0 only; the caller checks).

    Args:
        state: one of :data:`STATES`.
        step: the step ``checkpoints/last.pt`` holds.
        steps: ``train.steps`` of the run.
        extra: more fields (``signal``, ``error``).
    """
    if state not in STATES:
        raise ValueError(f"status state must be one of {STATES}, got {state!r}")
    record = {"state": state, "step": int(step), "steps": int(steps), **launch_identity(),
              "time": time.strftime("%Y-%m-%dT%H:%M:%S%z"), **extra}
    path = Path(run_dir) / STATUS_FILE
    fd, tmp = tempfile.mkstemp(prefix=f".{STATUS_FILE}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "w") as handle:
            json.dump(record, handle)
            handle.write("\n")
            handle.flush()
            os.fsync(handle.fileno())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return path


def read_status(run_dir: Path) -> Optional[dict[str, Any]]:
    """The run's status record, or None if it has none (a new run, or one from older code)."""
    path = Path(run_dir) / STATUS_FILE
    try:
        return json.loads(path.read_text())
    except FileNotFoundError:
        return None
    except (OSError, ValueError) as exc:
        raise ValueError(f"cannot read the run status {path}: {exc}") from None


def status_line(run_dir: Path) -> str:
    """``STATE STEP STEPS JOB_ID RESTART PATH`` on one line, for a shell's ``read``
    (``none 0 0 - 0 PATH`` for a run without a status file)."""
    record = read_status(run_dir) or {"state": "none", "step": 0, "steps": 0}
    job = record.get("job_id") or "-"
    path = Path(run_dir).resolve() / STATUS_FILE
    return f"{record['state']} {record['step']} {record['steps']} {job} {record.get('restart', 0)} {path}"


def main(argv: Optional[list[str]] = None) -> None:
    """``python ppmstereo/run_status.py RUN_DIR``: :func:`status_line`, without importing torch
    or the package (job scripts poll it)."""
    args = sys.argv[1:] if argv is None else argv
    if len(args) != 1:
        sys.exit("usage: python ppmstereo/run_status.py RUN_DIR")
    print(status_line(Path(args[0])))


if __name__ == "__main__":
    main()


__all__ = ["STATES", "STATUS_FILE", "launch_identity", "read_status", "status_line", "write_status"]
