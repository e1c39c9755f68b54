"""Validation combines sequences of different lengths frame-weighted (docs/protocol.md), in one
process and sharded over 2 gloo ranks: each sequence's metrics are recomputed here and weighted
by its frame count, which differs from weighting every sequence by 1."""

import json
from pathlib import Path

import pytest
import torch
import torch.multiprocessing as mp

import _runs
import ppmstereo.data
from ppmstereo.config import load_config
from ppmstereo.data.base import ConcatStereo
from ppmstereo.data.synthetic import SyntheticStereoVideo
from ppmstereo.evaluation.inference import windowed_inference
from ppmstereo.evaluation.metrics import aggregate, sequence_metrics
from ppmstereo.networks import build_model
from ppmstereo.training import validation
from ppmstereo.training.distributed import DistInfo

CONFIG = str(_runs.REPO / "configs" / "train" / "synthetic.yaml")
LENGTHS = (5, 2, 3)  # frames of the three validation sequences


def _cfg():
    return load_config(CONFIG, [*_runs.TINY, "train.val_max_sequences=-1", "eval.kernel_size=2", "eval.stride=1"])


def _val_set(*_args) -> ConcatStereo:
    return ConcatStereo([SyntheticStereoVideo("val", 1, n, 32, 64, seed=11 + i) for i, n in enumerate(LENGTHS)])


def _model(cfg):
    torch.manual_seed(0)
    return build_model(cfg.model).eval()


def _expected(cfg) -> tuple[dict, dict]:
    """(frame-weighted, equally weighted) aggregates, from each sequence's own metrics."""
    model, per = _model(cfg), []
    for sample in (_val_set()[i] for i in range(len(LENGTHS))):
        with torch.no_grad():
            pred = windowed_inference(model, sample["left"], sample["right"], kernel_size=cfg.eval.kernel_size,
                                      stride=cfg.eval.stride, iters=cfg.model.test_iters, windows=cfg.eval.windows)
        pred = pred.abs() if cfg.eval.abs_disparity else pred
        per.append((sequence_metrics(pred, sample["disparity"], sample["valid"], tepe=cfg.eval.tepe),
                    sample["left"].shape[0]))
    return aggregate(per), aggregate([(m, 1) for m, _ in per])


def _check(got: dict, weighted: dict, equal: dict) -> None:
    assert set(got) == set(weighted)
    for key in ("disp_epe_mean", "disp_epe_bad_3px", "disp_temp_epe_mean"):
        assert got[key] == pytest.approx(weighted[key], rel=1e-5, abs=1e-7), key
        assert abs(weighted[key] - equal[key]) > 1e-3 * abs(weighted[key]), f"{key}: the lengths do not matter here"


def test_validation_is_frame_weighted_in_one_process(monkeypatch):
    monkeypatch.setattr(ppmstereo.data, "build_dataset", _val_set)
    cfg = _cfg()
    weighted, equal = _expected(cfg)
    _check(validation.validate(_model(cfg), cfg, torch.device("cpu")), weighted, equal)


def _rank(rank: int, init: str, out: str) -> None:
    import torch.distributed as dist

    torch.set_num_threads(1)
    ppmstereo.data.build_dataset = _val_set
    dist.init_process_group("gloo", init_method=f"file://{init}", rank=rank, world_size=2)
    cfg = _cfg()
    got = validation.validate(_model(cfg), cfg, torch.device("cpu"), DistInfo(rank=rank, world_size=2))
    Path(out, f"{rank}.json").write_text(json.dumps(got))
    dist.destroy_process_group()


def test_validation_is_frame_weighted_across_two_ranks(tmp_path):
    mp.start_processes(_rank, args=(str(tmp_path / "init"), str(tmp_path)), nprocs=2, start_method="fork")
    cfg = _cfg()
    weighted, equal = _expected(cfg)
    ranks = [json.loads((tmp_path / f"{r}.json").read_text()) for r in (0, 1)]
    assert ranks[0] == ranks[1]  # rank 0 has sequences 0 and 2 (8 frames), rank 1 sequence 1 (2)
    _check(ranks[0], weighted, equal)
