"""Gradient accumulation: one process accumulating A micro-batches takes the steps that A ranks
take (the same clips, the same gradient), and resumes bit-exactly mid-run."""

import os
import signal
import subprocess
import sys

import pytest
import torch

import _runs
from ppmstereo.config import load_config
from ppmstereo.checkpoint import load_checkpoint
from ppmstereo.training.distributed import ResumableShardSampler

CONFIG = str(_runs.REPO / "configs" / "train" / "synthetic.yaml")


@pytest.mark.parametrize("batch", [1, 2])
def test_sampler_reads_the_virtual_ranks_shards_step_by_step(batch):
    ranks = [ResumableShardSampler(13, rank=r, world_size=2, seed=4, batch_size=batch) for r in range(2)]
    accumulating = ResumableShardSampler(13, rank=0, world_size=1, seed=4, accumulate=2, batch_size=batch)
    for s in (*ranks, accumulating):
        s.set_epoch(3)
    shards = [list(s) for s in ranks]
    expected = [i for step in range(len(shards[0]) // batch) for shard in shards
                for i in shard[step * batch:(step + 1) * batch]]
    assert list(accumulating) == expected and len(accumulating) == len(expected)
    # rank 1 of 2, accumulating 2: virtual ranks 2 and 3 of 4
    r1 = ResumableShardSampler(13, rank=1, world_size=2, seed=4, accumulate=2, batch_size=batch)
    v = [ResumableShardSampler(13, rank=r, world_size=4, seed=4, batch_size=batch) for r in (2, 3)]
    for s in (r1, *v):
        s.set_epoch(3)
    v2, v3 = list(v[0]), list(v[1])
    assert list(r1)[:2 * batch] == v2[:batch] + v3[:batch]


def _args(tmp_path, name, batch, *extra):
    return [*_runs.TINY, "data.synthetic.num_train=8", f"train.batch_size={batch}", "train.steps=3",
            "train.save_every=0", f"run.dir={tmp_path}", f"run.name={name}", *extra]


def _train(args, nproc=1):
    cmd = _runs.torchrun(args, nproc=nproc) if nproc > 1 else [sys.executable, str(_runs.REPO / "train.py"), *args]
    done = subprocess.run(cmd, env=_runs.env(), capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stderr[-3000:]


@pytest.mark.parametrize("batch", [1, 2])
def test_one_process_accumulating_two_equals_two_ranks(tmp_path, batch):
    _train(_args(tmp_path, "ranks", batch), nproc=2)
    _train(_args(tmp_path, "accumulated", batch, "train.accumulate_steps=2", "train.ddp_backend=auto"))
    _train(_args(tmp_path, "plain", batch, "train.ddp_backend=auto"))
    ranks, accumulated, plain = (load_checkpoint(tmp_path / n / "checkpoints" / "last.pt")
                                 for n in ("ranks", "accumulated", "plain"))
    assert ranks["step"] == accumulated["step"] == 3
    # the data position counts optimizer steps: 4 clips per (virtual) rank an epoch
    assert accumulated["data_position"] == ranks["data_position"] == {"epoch": (3 * batch) // 4,
                                                                         "index": 3 % (4 // batch)}
    assert accumulated["clips_read_per_rank"] == [3 * 2 * batch]  # clips
    worst = max((ranks["model"][k].double() - accumulated["model"][k].double()).abs().max().item()
                for k in ranks["model"])
    assert worst <= 1e-6
    differ = [k for k in ranks["model"] if not torch.equal(ranks["model"][k], accumulated["model"][k])]
    assert not differ, f"expected bit-identical weights; largest difference {worst:.3g} in {differ[:3]}"
    assert any(not torch.equal(plain["model"][k], accumulated["model"][k]) for k in plain["model"])
    log = (tmp_path / "accumulated" / "train.log").read_text()
    assert "step 3/3" in log and "step 6/" not in log


def test_resume_mid_run_is_bit_exact_with_accumulation(tmp_path, monkeypatch):
    from ppmstereo.training import loop

    overrides = [*_runs.TINY, "data.synthetic.num_train=5", "train.accumulate_steps=2", "train.steps=5",
                 "train.save_every=0", "train.ddp_backend=auto", f"run.dir={tmp_path}"]
    loop.run_training(load_config(CONFIG, [*overrides, "run.name=straight"]))

    real, calls = loop.train_step, []

    def stop_after_two(*args, **kwargs):
        calls.append(1)
        result = real(*args, **kwargs)
        if len(calls) == 2:
            os.kill(os.getpid(), signal.SIGUSR1)
        return result

    monkeypatch.setattr(loop, "train_step", stop_after_two)
    loop.run_training(load_config(CONFIG, [*overrides, "run.name=stopped"]))
    stopped = load_checkpoint(tmp_path / "stopped" / "checkpoints" / "last.pt")
    assert stopped["step"] == 2 and stopped["data_position"] == {"epoch": 0, "index": 2}
    monkeypatch.setattr(loop, "train_step", real)
    loop.run_training(load_config(CONFIG, [*overrides, "run.name=stopped"]))
    # 5 clips, 2 a step: an epoch is 2 steps, so the run crosses two epoch boundaries
    _runs.assert_same_weights(tmp_path / "straight" / "checkpoints" / "last.pt",
                              tmp_path / "stopped" / "checkpoints" / "last.pt")


def test_compile_with_accumulation_under_ddp_is_refused(tmp_path):
    args = _args(tmp_path, "c", 1, "train.accumulate_steps=2", "train.compile=true")
    done = subprocess.run(_runs.torchrun(args), env=_runs.env(), capture_output=True, text=True, timeout=300)
    assert done.returncode != 0
    assert "train.compile=true with train.accumulate_steps > 1 on several processes is refused" in done.stderr


def test_a_non_finite_micro_batch_skips_the_whole_step(tmp_path, monkeypatch):
    from ppmstereo.networks import build_model
    from ppmstereo.training import loop

    cfg = load_config(CONFIG, [*_runs.TINY, "train.accumulate_steps=2", "train.steps=1", "train.save_every=0",
                               "train.ddp_backend=auto", f"run.dir={tmp_path}", "run.name=nan"])
    real_build, calls = loop.build_trainer, []

    def build_with_a_nan_second_micro_batch(*args, **kwargs):
        tr = real_build(*args, **kwargs)
        loss_fn = tr.loss_fn

        def loss(*a, **k):
            value, metrics = loss_fn(*a, **k)
            calls.append(1)
            return (value * float("nan"), metrics) if len(calls) == 2 else (value, metrics)

        tr.loss_fn = loss
        return tr

    monkeypatch.setattr(loop, "build_trainer", build_with_a_nan_second_micro_batch)
    loop.run_training(cfg)
    saved = load_checkpoint(tmp_path / "nan" / "checkpoints" / "last.pt")
    assert len(calls) == 2 and saved["nonfinite_total"] == 1 and saved["step"] == 1
    torch.manual_seed(cfg.train.seed)
    initial = build_model(cfg.model).state_dict()
    assert all(torch.equal(initial[k], saved["model"][k]) for k in initial), "the skipped step changed weights"
    assert "non-finite loss, update skipped" in (tmp_path / "nan" / "train.log").read_text()
