"""Stop signals through a real torchrun agent, and loader workers that survive them.

torchrun (2.13), told to handle SIGUSR1 as the job scripts tell it, forwards the signal to its
workers, which save ``last.pt`` at the next step and write ``status.json`` ``stopped``; torchrun
itself then exits 1 (asserted: a later torch that passes the workers' code on would be noticed,
and docs/cluster.md would have to say so).
"""

import os
import signal
import subprocess

import pytest
import torch

from ppmstereo.config import load_config
from ppmstereo.checkpoint import load_checkpoint
import _runs


@pytest.mark.parametrize("sig", [signal.SIGUSR1, signal.SIGTERM])
def test_signal_to_torchrun_agent_saves_and_reports_stopped(tmp_path, sig):
    args = [*_runs.TINY, "train.steps=400", f"run.dir={tmp_path}", "run.name=r"]
    proc = subprocess.Popen(_runs.torchrun(args), env=_runs.env(), stdout=subprocess.DEVNULL,
                            stderr=subprocess.PIPE, text=True)
    _runs.wait_for_step(proc, tmp_path / "r", 3)
    proc.send_signal(sig)
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 1, f"torchrun's exit code after a handled signal changed: {proc.returncode}"
    status = _runs.status(tmp_path / "r")
    assert status["state"] == "stopped" and status["signal"] == sig.name, (status, err[-2000:])
    saved = load_checkpoint(tmp_path / "r" / "checkpoints" / "last.pt")
    assert 3 <= saved["step"] == status["step"] < 400 and saved["world_size"] == 2
    assert f"stopped by {sig.name} at step {saved['step']}" in (tmp_path / "r" / "train.log").read_text()


def test_loader_workers_survive_a_stop_signal(tmp_path):
    """torchrun signals each worker's process group: the loader's workers get it too."""
    from ppmstereo.training.distributed import DistInfo
    from ppmstereo.training.loop import build_train_loader

    cfg = load_config(str(_runs.REPO / "configs" / "train" / "synthetic.yaml"),
                      [*_runs.TINY, "train.num_workers=2", f"run.dir={tmp_path}"])
    _, _, loader = build_train_loader(cfg, DistInfo())
    assert loader.multiprocessing_context.get_start_method() == "fork"
    batches = iter(loader)
    next(batches)  # the workers are up
    for worker in batches._workers:
        for sig in (signal.SIGUSR1, signal.SIGTERM):
            os.kill(worker.pid, sig)
    rest = list(batches)  # a dead worker raises "DataLoader worker (pid N) exited unexpectedly"
    assert len(rest) == len(loader) - 1 and all(b.left.shape[0] == 1 for b in rest)
    assert all(w.exitcode in (None, 0) for w in batches._workers)
    assert torch.isfinite(rest[-1].left).all()


def test_stop_during_validation_ends_it_after_one_sequence_and_resume_validates(tmp_path, monkeypatch):
    """The stop flag is read between validation sequences: a stop there waits for one sequence,
    the step's checkpoint (written before its validation) is what resumes, and the resumed run
    validates that step first."""
    import ppmstereo.evaluation.inference as inference
    from ppmstereo.training import loop

    overrides = [*_runs.TINY, "data.synthetic.num_val=3", "data.synthetic.eval_frames=3", "eval.kernel_size=3",
                 "model.test_iters=1", "train.steps=4", "train.val_every=2", "train.ddp_backend=auto",
                 f"run.dir={tmp_path}", "run.name=v"]
    real, calls = inference.windowed_inference, []

    def signalled(*args, **kwargs):  # the stop arrives while the first sequence is predicted
        calls.append(1)
        if len(calls) == 1:
            os.kill(os.getpid(), signal.SIGUSR1)
        return real(*args, **kwargs)

    monkeypatch.setattr(inference, "windowed_inference", signalled)
    config = str(_runs.REPO / "configs" / "train" / "synthetic.yaml")
    loop.run_training(load_config(config, overrides))
    run = tmp_path / "v"
    assert len(calls) == 1, "validation went on after the stop"
    status = _runs.status(run)
    assert status["state"] == "stopped" and status["step"] == 2 and status["signal"] == "SIGUSR1"
    saved = load_checkpoint(run / "checkpoints" / "last.pt")
    assert saved["step"] == 2 and saved["validated_step"] == 0
    log = (run / "train.log").read_text()
    assert "validation at step 2 interrupted by a stop signal" in log
    assert "stopped by SIGUSR1 at step 2 (during its validation)" in log

    monkeypatch.setattr(inference, "windowed_inference", real)
    loop.run_training(load_config(config, overrides))
    resumed = (run / "train.log").read_text().split("resumed from", 1)[1]
    assert "step 2 was saved but not validated" in resumed
    assert resumed.index("validation at step 2 (") < resumed.index("step 3/4")
    assert _runs.status(run)["state"] == "finished"
    assert load_checkpoint(run / "checkpoints" / "last.pt")["validated_step"] == 4
