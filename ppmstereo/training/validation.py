"""Validation during training: the windowed protocol on ``data.val``, sharded over the ranks,
combined frame-weighted, and its record in the log (docs/protocol.md)."""

from __future__ import annotations

import time
from typing import TYPE_CHECKING, Callable, Optional

import torch
from omegaconf import DictConfig
from torch import nn

from ppmstereo.errors import UserError
from ppmstereo.training.distributed import DistInfo, barrier, gather_objects, main_process_first
from ppmstereo.training.seeded_dataset import SeededDataset

if TYPE_CHECKING:  # the loop's bundle of model, config, logger (duck-typed here)
    from ppmstereo.training.trainer import Trainer


def validation_amp(cfg: DictConfig, device: torch.device) -> str:
    """``train.val_amp``: ``auto`` is bf16 on CUDA and fp32 elsewhere."""
    amp = cfg.train.val_amp
    if amp == "auto":
        return "bf16" if device.type == "cuda" else "none"
    return amp


def validation_count(sequences: int, max_sequences: int) -> int:
    """How many of ``data.val``'s sequences a validation runs (``train.val_max_sequences``, -1 = all)."""
    return sequences if max_sequences < 0 else min(sequences, max_sequences)


def validation_shard(count: int, info: Optional[DistInfo]) -> range:
    """The validation sequences this rank evaluates: every ``world_size``-th from its rank."""
    if info is None or not info.enabled:
        return range(count)
    return range(info.rank, count, info.world_size)


@torch.no_grad()
def validate(
    model: nn.Module, cfg: DictConfig, device: torch.device, info: Optional[DistInfo] = None,
    should_stop: Optional[Callable[[], bool]] = None,
) -> Optional[dict[str, float]]:
    """Windowed inference (docs/protocol.md) + sequence metrics on ``cfg.data.val``, frame-weighted.

    With ``info`` of a distributed run every rank evaluates its shard (:func:`validation_shard`);
    the per-sequence results are gathered and combined in sequence order on every rank, the
    numbers one process gets.

    Args:
        should_stop: asked before each sequence, by every rank the same number of times (a
            collective decision, e.g. a stop signal on any rank); when it says so the validation
            ends there and None is returned, so a stop waits for one sequence, not the whole pass.
    """
    from ppmstereo.data import build_dataset
    from ppmstereo.evaluation.inference import windowed_inference
    from ppmstereo.evaluation.metrics import aggregate, sequence_metrics

    with main_process_first(info if info is not None else DistInfo()):
        dataset = SeededDataset(build_dataset(cfg.data, "val"), seed=cfg.train.seed)
    count = validation_count(len(dataset), cfg.train.val_max_sequences)
    was_training = model.training
    model.eval()
    amp = validation_amp(cfg, device)
    results = []
    shard = list(validation_shard(count, info))
    turns = -(-count // info.world_size) if info is not None and info.enabled else count
    for turn in range(turns):  # as many turns on every rank, so should_stop stays collective
        if should_stop is not None and should_stop():
            model.train(was_training)
            return None
        if turn >= len(shard):
            continue
        index = shard[turn]
        sample = dataset[index]
        if "disparity" not in sample:
            raise UserError(f"validation set {cfg.data.val[0].name!r} has no ground truth")
        pred = windowed_inference(
            model, sample["left"].to(device), sample["right"].to(device),
            kernel_size=cfg.eval.kernel_size, stride=cfg.eval.stride, iters=cfg.model.test_iters,
            windows=cfg.eval.windows, amp=amp,
        )
        pred = pred.abs() if cfg.eval.abs_disparity else pred  # as evaluate.py scores it
        metrics = sequence_metrics(pred.cpu(), sample["disparity"], sample["valid"], tepe=cfg.eval.tepe)
        results.append((index, metrics, int(sample["left"].shape[0])))
    model.train(was_training)
    if info is not None and info.enabled:
        results = [r for part in gather_objects(results, info) for r in part]
    results.sort(key=lambda r: r[0])
    return aggregate([(m, n) for _, m, n in results]) if results else {}


def run_validation(tr: "Trainer", step: int, should_stop: Optional[Callable[[], bool]] = None) -> bool:
    """Validate on every rank's shard, combine, log on rank 0 (the allocator's cache released
    first); False if a stop signal ended it early (nothing is logged then)."""
    start = time.perf_counter()
    if tr.info.device.type == "cuda":
        torch.cuda.empty_cache()  # the training step's cached blocks, for the validation windows
    metrics = validate(tr.bare_model, tr.cfg, tr.info.device, tr.info, should_stop=should_stop)
    if tr.info.device.type == "cuda":
        torch.cuda.empty_cache()
    if metrics is None:
        tr.logger.info(f"validation at step {step} interrupted by a stop signal; a resumed run validates "
                       "that step first")
        return False
    if tr.info.is_main:
        tr.logger.scalars(step, metrics, "val")
        text = " ".join(f"{k}={v:.4g}" for k, v in sorted(metrics.items()))
        tr.logger.info(f"validation at step {step} ({time.perf_counter() - start:.1f}s, "
                       f"{tr.info.world_size} rank(s)): {text}")
    barrier(tr.info)
    return True


def validation_due(cfg: DictConfig, step: int) -> bool:
    """Whether ``step`` is validated: every ``train.val_every`` steps, and the last step unless -1."""
    every = cfg.train.val_every
    return step > 0 and every >= 0 and ((every > 0 and step % every == 0) or step == cfg.train.steps)
