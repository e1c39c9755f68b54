"""The shipped job scripts on a real one-node Slurm (tests/_slurm.py): the time limit's warning
stops the run, the script requeues it, a later job finishes it, and the result is the
uninterrupted run's bit for bit; a crash and ``scancel`` are not requeued.

Each job of the chain gets the warning again (Slurm re-arms it), 0-30 s after it starts
(slurmctld checks time limits every 30 s), so the training is sized to outlast the first warning
on any machine: about 32 s of steps, from the reference run's measured rate.
"""

import math
import socket
import subprocess
import time

import pytest

import _runs
import _slurm

pytestmark = pytest.mark.skipif(_slurm.missing_reason() is not None, reason=str(_slurm.missing_reason()))
ENDED = ("COMPLETED", "FAILED", "CANCELLED", "TIMEOUT", "NODE_FAIL", "OUT_OF_MEMORY", "PREEMPTED")
TRAINING_SECONDS = 32  # longer than the at most 30 s to the first warning, minus the ~8 s start-up


@pytest.fixture(scope="module")
def slurm(tmp_path_factory):
    cluster = _slurm.Slurm(tmp_path_factory.mktemp("slurm"))
    try:
        cluster.start()
        yield cluster
    finally:
        cluster.stop()


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    """(steps, last.pt) of an uninterrupted 2-rank torchrun run lasting about TRAINING_SECONDS."""
    root = tmp_path_factory.mktemp("reference")
    steps = 120
    for attempt in range(2):
        name = f"ref{attempt}"
        args = [*_runs.TINY, f"train.steps={steps}", "train.log_every=10", f"run.dir={root}", f"run.name={name}"]
        done = subprocess.run(_runs.torchrun(args), env=_runs.env(), capture_output=True, text=True, timeout=600)
        assert done.returncode == 0, done.stderr[-3000:]
        rate = _runs.steps_per_second(root / name)
        if steps / rate >= TRAINING_SECONDS - 5:
            return steps, root / name / "checkpoints" / "last.pt"
        steps = math.ceil(TRAINING_SECONDS * rate)
    raise AssertionError("the reference run stayed too short")


def _submit(slurm, tmp_path, script, *sbatch_args, train_args, extra_env=None):
    env = {**_runs.env(), "GPUS_PER_NODE": "2", **(extra_env or {})}
    job = slurm.sbatch("--exclusive", "-o", str(tmp_path / "job.out"), *sbatch_args, script, *train_args,
                       cwd=_runs.REPO, env=env)
    return job


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.mark.parametrize("script", ["scripts/slurm/train.sbatch", "scripts/slurm/train_multinode.sbatch"])
def test_time_limit_requeues_until_done_and_equals_one_run(slurm, reference, tmp_path, script):
    steps, straight = reference
    args = [*_runs.TINY, f"train.steps={steps}", f"run.dir={tmp_path}", "run.name=r"]
    nodes = ["--nodes=1"] if "multinode" in script else []
    start = time.monotonic()
    # a command-line --signal overrides the header's B:USR1@300 (longer than this job)
    job = _submit(slurm, tmp_path, script, "--time=1", "--signal=B:USR1@50", *nodes, train_args=args,
                  extra_env={"MASTER_PORT": str(_free_port())})
    fields = slurm.wait_for(job, ENDED, timeout=600)
    out = (tmp_path / "job.out").read_text(errors="replace")
    assert fields["JobState"] == "COMPLETED", out[-4000:]
    restarts = int(fields["Restarts"])
    assert restarts >= 1, out[-4000:]
    assert out.count("requeueing: the next job resumes from step") == restarts
    assert out.count("time-limit warning (USR1)") >= restarts
    status = _runs.status(tmp_path / "r")
    assert status["state"] == "finished" and status["step"] == steps and status["job_id"] == str(job)
    assert status["restart"] == restarts
    _runs.assert_same_weights(straight, tmp_path / "r" / "checkpoints" / "last.pt")
    print(f"{script}: {restarts} requeue(s), {time.monotonic() - start:.0f} s")


def test_crashing_run_is_not_requeued(slurm, tmp_path):
    args = [*_runs.TINY, "train.steps=1000", "train.init_weights=/nonexistent/weights.pt",
            f"run.dir={tmp_path}", "run.name=r"]
    job = _submit(slurm, tmp_path, "scripts/slurm/train.sbatch", "--time=1", "--signal=B:USR1@50", train_args=args)
    fields = slurm.wait_for(job, ENDED, timeout=300)
    out = (tmp_path / "job.out").read_text(errors="replace")
    assert fields["JobState"] == "FAILED" and fields["Restarts"] == "0", out[-3000:]
    assert "not requeued" in out and "requeueing" not in out
    assert _runs.status(tmp_path / "r")["state"] == "failed"


def test_scancel_saves_and_is_not_requeued(slurm, tmp_path):
    args = [*_runs.TINY, "train.steps=100000", f"run.dir={tmp_path}", "run.name=r"]
    job = _submit(slurm, tmp_path, "scripts/slurm/train.sbatch", "--time=10", train_args=args)
    log = tmp_path / "r" / "train.log"
    deadline = time.monotonic() + 180
    while not (log.exists() and "step 3/" in log.read_text()):
        assert time.monotonic() < deadline, slurm.job(job)
        time.sleep(0.2)
    subprocess.run(["scancel", str(job)], env=slurm.env, check=True)
    fields = slurm.wait_for(job, ENDED, timeout=120)
    time.sleep(3)
    fields = slurm.job(job)
    out = (tmp_path / "job.out").read_text(errors="replace")
    assert fields["JobState"] == "CANCELLED" and fields["Restarts"] == "0", out[-3000:]
    assert "SIGTERM: the job is ending (not requeued by this script)" in out and "requeueing" not in out
    status = _runs.status(tmp_path / "r")
    assert status["state"] == "stopped" and status["signal"] == "SIGTERM", status


def test_the_job_script_resumes_a_plug_in_run(slurm, tmp_path):
    """A run of the LRU example policy (``imports=[examples/lru_policy.py]``, relative to the
    repository the job starts in) stopped at step 2 is resumed by the one-node job script and
    finishes; the plug-in's options are its checkpoint's."""
    plugin = ["imports=[examples/lru_policy.py]", "model.memory.policy=lru", "model.memory.k=2"]
    first = [*_runs.TINY, *plugin, "train.steps=2", f"run.dir={tmp_path}", "run.name=r"]
    done = subprocess.run(_runs.torchrun(first), cwd=_runs.REPO, env=_runs.env(), capture_output=True, text=True,
                          timeout=600)
    assert done.returncode == 0, done.stderr[-3000:]
    job = _submit(slurm, tmp_path, "scripts/slurm/train.sbatch", "--time=5",
                  train_args=[*_runs.TINY, *plugin, "train.steps=4", f"run.dir={tmp_path}", "run.name=r"])
    fields = slurm.wait_for(job, ENDED, timeout=600)
    out = (tmp_path / "job.out").read_text(errors="replace")
    assert fields["JobState"] == "COMPLETED", out[-4000:]
    assert "starting at step 2" in out, out[-4000:]
    status = _runs.status(tmp_path / "r")
    assert status["state"] == "finished" and status["step"] == 4 and status["job_id"] == str(job)
    from ppmstereo.checkpoint import load_checkpoint

    stored = load_checkpoint(tmp_path / "r" / "checkpoints" / "last.pt")["config"]
    assert stored["model"]["memory"]["policy"] == "lru" and list(stored["model"]["memory"]["options"]) == ["lru"]
