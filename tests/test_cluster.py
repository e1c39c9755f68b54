"""A cluster run's guards: sharded validation equals one process's, a shared run directory is
checked, a run that stopped inside its validation validates that step first on resume."""

import json
import os
from pathlib import Path

import pytest
import torch
import torch.distributed as dist
import torch.multiprocessing as mp

from ppmstereo.config import load_config
from ppmstereo.errors import UserError
from ppmstereo.training import loop
from ppmstereo.training.distributed import DistInfo, any_true, check_shared_dir
from ppmstereo.training import validation
from ppmstereo.training.validation import validate, validation_shard

ROOT = Path(__file__).resolve().parents[1]
CONFIG = str(ROOT / "configs" / "train" / "synthetic.yaml")
TINY = [
    "data.synthetic.height=32", "data.synthetic.width=64", "data.synthetic.num_frames=2",
    "data.synthetic.num_train=4", "data.synthetic.num_val=3", "data.synthetic.eval_frames=3",
    "model.train_iters=2", "model.test_iters=2", "train.batch_size=1", "train.log_every=1",
    "train.image_every=0", "train.device=cpu", "eval.kernel_size=3",
]


def _model(cfg):
    from ppmstereo.networks import build_model

    torch.manual_seed(0)
    return build_model(cfg.model).eval()


def _worker(rank: int, world: int, init_file: str, out_dir: str) -> None:
    torch.set_num_threads(1)
    dist.init_process_group("gloo", init_method=f"file://{init_file}", rank=rank, world_size=world)
    try:
        info = DistInfo(rank=rank, world_size=world)
        cfg = load_config(CONFIG, TINY)
        metrics = validate(_model(cfg), cfg, torch.device("cpu"), info)
        # a stop on rank 1 only, before the second turn: both ranks end there (rank 1 has no
        # second sequence, and still takes its turn at the collective)
        turns = []

        def stop_on_rank1_second_turn() -> bool:
            turns.append(1)
            return any_true(rank == 1 and len(turns) == 2, info)

        stopped = validate(_model(cfg), cfg, torch.device("cpu"), info, should_stop=stop_on_rank1_second_turn)
        shared = Path(out_dir) / "shared"
        shared.mkdir(exist_ok=True)
        check_shared_dir(shared, info)  # one directory: passes
        local = Path(out_dir) / f"local{rank}"  # node-local disks: each rank its own
        local.mkdir(exist_ok=True)
        try:
            check_shared_dir(local, info)
            refused = ""
        except UserError as exc:
            refused = str(exc)
        result = {"metrics": metrics, "shard": list(validation_shard(3, info)), "refused": refused,
                  "stopped": stopped, "turns": len(turns)}
        (Path(out_dir) / f"rank{rank}.json").write_text(json.dumps(result))
    finally:
        dist.destroy_process_group()


def test_two_ranks_validate_different_clips_and_combine_to_one_process(tmp_path):
    mp.spawn(_worker, args=(2, str(tmp_path / "init"), str(tmp_path)), nprocs=2, join=True)
    ranks = [json.loads((tmp_path / f"rank{r}.json").read_text()) for r in range(2)]
    assert ranks[0]["shard"] == [0, 2] and ranks[1]["shard"] == [1]
    cfg = load_config(CONFIG, TINY)
    single = validate(_model(cfg), cfg, torch.device("cpu"))
    for r in ranks:
        assert r["metrics"].keys() == single.keys()
        for key, value in single.items():
            assert r["metrics"][key] == pytest.approx(value, rel=1e-6, abs=1e-9), key
        assert "not shared by every rank" in r["refused"] and "[1]" in r["refused"]
        assert r["stopped"] is None and r["turns"] == 2


def test_val_amp_auto_is_bf16_on_cuda_only():
    cfg = load_config(CONFIG, TINY)
    assert validation.validation_amp(cfg, torch.device("cpu")) == "none"
    assert validation.validation_amp(cfg, torch.device("cuda")) == "bf16"
    assert validation.validation_amp(load_config(CONFIG, [*TINY, "train.val_amp=none"]), torch.device("cuda")) == "none"


def test_killed_during_validation_resumes_and_validates_that_step(tmp_path, monkeypatch):
    overrides = [*TINY, "train.steps=4", "train.val_every=2", "train.save_every=0",
                 f"run.dir={tmp_path}", "run.name=v"]
    real = validation.validate

    def dies(*args, **kwargs):
        raise RuntimeError("killed during validation")

    monkeypatch.setattr(validation, "validate", dies)
    with pytest.raises(RuntimeError, match="killed during validation"):
        loop.run_training(load_config(CONFIG, overrides))
    from ppmstereo.checkpoint import load_checkpoint

    saved = load_checkpoint(tmp_path / "v" / "checkpoints" / "last.pt")
    assert saved["step"] == 2 and saved["validated_step"] == 0  # on disk before the validation

    monkeypatch.setattr(validation, "validate", real)
    loop.run_training(load_config(CONFIG, overrides))
    log = (tmp_path / "v" / "train.log").read_text().split("resumed from", 1)[1]
    assert "step 2 was saved but not validated" in log
    assert log.index("validation at step 2") < log.index("step 3/4")
    assert "validation at step 4" in log
    final = load_checkpoint(tmp_path / "v" / "checkpoints" / "last.pt")
    assert final["step"] == 4 and final["validated_step"] == 4
