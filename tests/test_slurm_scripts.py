"""The job scripts' decisions, without a scheduler: ``scripts/slurm/train.sbatch`` run by bash with
a stand-in ``torchrun`` (a process that writes the run's status.json as the training does) and a
stand-in ``scontrol`` that records what it was asked. The real Slurm runs are tests/test_slurm.py.
"""

import json
import os
import signal
import stat
import subprocess
import sys
import time
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
JOB = "4242"

# The stand-in for torchrun: like train.py, it installs its USR1/TERM handler only after a
# start-up delay (a signal before that kills it), then reports "running"; a stop makes it
# report "stopped" at step START+5. FAKE_MODE: stop | finish | crash (after the stop) |
# stall (stopped without a new step).
FAKE_TORCHRUN = r"""#!/usr/bin/env python3
import json, os, signal, sys, time
path, mode, start = os.environ["FAKE_STATUS"], os.environ["FAKE_MODE"], int(os.environ.get("FAKE_START", "0"))
def write(state, step):
    with open(path + ".tmp", "w") as f:
        json.dump({"state": state, "step": step, "steps": 100, "job_id": os.environ.get("SLURM_JOB_ID"),
                   "restart": int(os.environ.get("SLURM_RESTART_COUNT", "0"))}, f)
    os.replace(path + ".tmp", path)
time.sleep(float(os.environ.get("FAKE_STARTUP", "1.5")))
got = []
for s in (signal.SIGUSR1, signal.SIGTERM):
    signal.signal(s, lambda n, f: got.append(signal.Signals(n).name))
write("running", start)
with open(os.environ["FAKE_LOG"], "a") as log:
    log.write(f"args {' '.join(sys.argv[1:])}\n")
deadline = time.time() + 60
while mode in ("stop", "stall", "crash") and not got and time.time() < deadline:
    time.sleep(0.05)
if mode == "crash":
    write("failed", start); sys.exit(1)
if mode == "finish":
    write("finished", 100); sys.exit(0)
with open(os.environ["FAKE_LOG"], "a") as log:
    log.write(f"got {got}\n")
write("stopped", start if mode == "stall" else start + 5)
sys.exit(1)  # torchrun's code after a signal it handled
"""
# A python that takes 2 s longer over ``train.py --status`` (the first status call; torch-free, it
# is quicker than the 0.5 s at which the tests below signal "during" it), then runs the real one.
SLOW_STATUS_PYTHON = """#!/bin/sh
case "$*" in *--status*) sleep 2 ;; esac
exec {python} "$@"
"""
FAKE_SCONTROL = """#!/bin/sh
echo "scontrol $*" >> "$FAKE_LOG"
exit "${FAKE_SCONTROL_RC:-0}"
"""


def _stub(folder: Path, name: str, text: str) -> None:
    path = folder / name
    path.write_text(text)
    path.chmod(path.stat().st_mode | stat.S_IEXEC)


def _start(tmp_path, mode, start=0, scontrol_rc=0, restart="0", startup=1.5, slow_status=False):
    stubs = tmp_path / "bin"
    stubs.mkdir(exist_ok=True)
    if slow_status:
        _stub(stubs, "python", SLOW_STATUS_PYTHON.format(python=sys.executable))
    _stub(stubs, "torchrun", FAKE_TORCHRUN)
    _stub(stubs, "scontrol", FAKE_SCONTROL)
    run = tmp_path / "runs" / "r"
    run.mkdir(parents=True, exist_ok=True)
    if start:
        (run / "status.json").write_text(json.dumps({"state": "stopped", "step": start, "steps": 100,
                                                      "job_id": JOB, "restart": 0}))
    env = {**os.environ, "PATH": f"{stubs}:{os.environ['PATH']}", "SLURM_JOB_ID": JOB,
           "SLURM_RESTART_COUNT": restart, "SLURM_SUBMIT_DIR": str(REPO), "GPUS_PER_NODE": "2",
           "FAKE_STATUS": str(run / "status.json"), "FAKE_MODE": mode, "FAKE_START": str(start),
           "FAKE_LOG": str(tmp_path / "calls.log"), "FAKE_SCONTROL_RC": str(scontrol_rc),
           "FAKE_STARTUP": str(startup)}
    cmd = ["bash", str(REPO / "scripts" / "slurm" / "train.sbatch"), f"run.dir={tmp_path / 'runs'}", "run.name=r"]
    return subprocess.Popen(cmd, env=env, cwd=tmp_path, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)


def _calls(tmp_path) -> str:
    path = tmp_path / "calls.log"
    return path.read_text() if path.exists() else ""


def _finish(proc) -> tuple[int, str]:
    out, _ = proc.communicate(timeout=120)
    return proc.returncode, out


@pytest.mark.parametrize("delay", [0.5, 3.0])
def test_an_early_warning_waits_for_the_run_then_requeues(tmp_path, delay):
    """USR1 before the training has its handler (it would die of it) is held until status.json
    says running for this job and restart, then forwarded; a stopped run that advanced requeues.
    At 0.5 s the script is still reading the status (train.py --status, made 2 s slower); at 3 s
    its stand-in torchrun is started but not ready (4 s start-up)."""
    proc = _start(tmp_path, "stop", startup=4.0, slow_status=delay < 1)
    time.sleep(delay)
    proc.send_signal(signal.SIGUSR1)
    code, out = _finish(proc)
    calls = _calls(tmp_path)
    assert code == 0, out
    assert "got ['SIGUSR1']" in calls, (calls, out)
    assert f"scontrol requeue {JOB}" in calls
    assert "--signals-to-handle SIGTERM,SIGINT,SIGHUP,SIGQUIT,SIGUSR1 --shutdown-timeout 200" in calls
    assert "--nproc_per_node 2" in calls and "run.name=r" in calls
    assert "requeueing: the next job resumes from step 5" in out


def test_a_failed_requeue_exits_non_zero(tmp_path):
    proc = _start(tmp_path, "stop", scontrol_rc=1)
    time.sleep(3)
    proc.send_signal(signal.SIGUSR1)
    code, out = _finish(proc)
    assert code == 4 and "scontrol requeue failed" in out, out


def test_a_finished_run_exits_zero_without_requeue(tmp_path):
    code, out = _finish(_start(tmp_path, "finish"))
    assert code == 0 and "scontrol" not in _calls(tmp_path), out


def test_a_crash_after_the_warning_is_not_requeued(tmp_path):
    proc = _start(tmp_path, "crash")
    time.sleep(3)
    proc.send_signal(signal.SIGUSR1)
    code, out = _finish(proc)
    assert code == 1 and "scontrol" not in _calls(tmp_path) and "not requeued" in out, out


def test_no_progress_in_the_job_is_not_requeued(tmp_path):
    """A stop that saved no new step (the job could not advance) must not loop."""
    proc = _start(tmp_path, "stall", start=7, restart="1")
    time.sleep(3)
    proc.send_signal(signal.SIGUSR1)
    code, out = _finish(proc)
    assert code == 3 and "scontrol" not in _calls(tmp_path) and "no step was saved in this job" in out, out


@pytest.mark.parametrize("delay", [0.5, 3.0])
def test_term_never_requeues(tmp_path, delay):
    """TERM (scancel, preemption, the limit itself) reaches every process from slurmstepd; here
    the stand-in gets it directly too, as it would. At 0.5 s it comes during the first status
    call (train.py parsing the config, made 2 s slower), whose output is redirected: it is still
    logged, and no training step is started."""
    proc = _start(tmp_path, "stop", slow_status=delay < 1)
    time.sleep(delay)
    proc.send_signal(signal.SIGTERM)
    pids = subprocess.run(["pgrep", "-f", str(tmp_path / "bin" / "torchrun")], capture_output=True, text=True).stdout.split()
    for pid in pids:
        os.kill(int(pid), signal.SIGTERM)
    code, out = _finish(proc)
    assert code == 143 and "scontrol" not in _calls(tmp_path), out
    assert "SIGTERM: the job is ending (not requeued by this script)" in out
    if delay < 1:  # the TERM came before the launch: no training step was started
        assert "args" not in _calls(tmp_path) and "not starting the training step" in out, out
