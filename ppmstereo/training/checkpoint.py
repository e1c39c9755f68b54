"""Training checkpoints: what a run saves, how it resumes, which step files it keeps.

:class:`TrainState` (the counters), :func:`save_training_checkpoint` (``last.pt`` first, then a
hard-linked ``step_XXXXXX.pt``, pruned to ``train.keep_last``), :func:`restore_training_state`
(every piece of training state back, the schedule recomputed when ``train.steps`` changed) and
the RNG capture/restore that makes a resumed run bit-identical to an uninterrupted one.

Reading and writing checkpoints lives in :mod:`ppmstereo.checkpoint` (below training,
evaluation, the converter and the demo).

Payload keys written by the training loop, besides ``format``/``version``/``config``/``model``::

    optimizer, scheduler, scaler   their state dicts (scaler may be None)
    step                 optimizer steps taken (skipped non-finite steps included)
    data_position        {"epoch": int, "index": int}: batches already consumed in that epoch
    rng, rng_per_rank    capture_rng_state() output (rank 0's, and every rank's)
    world_size           processes of the run that wrote it
    nonfinite_streak, nonfinite_total   skipped non-finite steps (loss or gradient norm)
    nonfinite_grad_total                those of them whose loss was finite but gradient was not
    amp_skipped_total                   steps the fp16 grad scaler skipped (not counted above)
    validated_step                      the last step whose validation finished
    weight_average                      train.ema_decay's average (ppmstereo/weight_average.py) or None
"""

from __future__ import annotations

import os
import random
import re
import warnings
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any, Mapping, Optional

import numpy as np
import torch
from torch import nn
from omegaconf import OmegaConf

from ppmstereo.checkpoint import load_state_dict_strict, save_checkpoint
from ppmstereo.training.distributed import barrier, gather_objects

if TYPE_CHECKING:  # the loop's bundle of model, optimizer, schedule, logger (duck-typed here)
    from ppmstereo.training.trainer import Trainer

_STEP_FILE = re.compile(r"^step_(\d+)\.pt$")


@dataclass
class TrainState:
    """Counters saved in every checkpoint (``data_position`` = epoch + batches consumed)."""

    step: int = 0
    epoch: int = 0
    index: int = 0
    nonfinite_streak: int = 0
    nonfinite_total: int = 0  # skipped steps: non-finite loss or gradient norm (train.max_nonfinite)
    nonfinite_grad_total: int = 0  # of those, a finite loss with a non-finite gradient norm
    amp_skipped_total: int = 0  # steps the fp16 grad scaler skipped (its own, not counted above)
    validated_step: int = 0  # the last step whose validation finished
    clips_read: int = 0  # by this rank (data.on_error=replace counts against it)
    replaced_total: int = 0  # samples data.on_error=replace swapped on this rank
    alpha_grad_signs: dict = field(default_factory=dict)  # per scale [#pos, #neg, #zero] (alpha_signs.py)


def restore_training_state(tr: "Trainer", payload: dict, path: Path) -> TrainState:
    """Load every piece of training state from a checkpoint payload."""
    # (a changed config was checked before the run directory was written: resume_check.py)
    load_state_dict_strict(tr.bare_model, payload["model"], f"checkpoint {path}")
    tr.optimizer.load_state_dict(payload["optimizer"])
    _restore_schedule(tr, payload["scheduler"], int(payload["step"]))
    if tr.scaler is not None and payload.get("scaler") is not None:
        tr.scaler.load_state_dict(payload["scaler"])
    per_rank = payload.get("rng_per_rank") or []
    if len(per_rank) == tr.info.world_size:
        restore_rng_state(per_rank[tr.info.rank])
    else:
        restore_rng_state(payload["rng"])
        if tr.info.enabled:
            tr.logger.warning("world size changed since the checkpoint: RNG streams are not exact")
    position = payload["data_position"]
    state = TrainState(
        step=int(payload["step"]), epoch=int(position["epoch"]), index=int(position["index"]),
        nonfinite_streak=int(payload.get("nonfinite_streak", 0)),
        nonfinite_total=int(payload.get("nonfinite_total", 0)),
        nonfinite_grad_total=int(payload.get("nonfinite_grad_total", 0)),
        amp_skipped_total=int(payload.get("amp_skipped_total", 0)),
        validated_step=int(payload.get("validated_step", payload["step"])),  # older files: assume done
        clips_read=_this_ranks(payload, "clips_read_per_rank", tr.info),
        replaced_total=_this_ranks(payload, "replaced_per_rank", tr.info),
        alpha_grad_signs={k: list(v) for k, v in (payload.get("alpha_grad_signs") or {}).items()},
    )
    tr.logger.info(f"resumed from {path} at step {state.step} (epoch {state.epoch}, batch {state.index})")
    return state


def _this_ranks(payload: dict, key: str, info: Any) -> int:
    """This rank's entry of a per-rank counter (0 if absent or saved at another world size)."""
    values = payload.get(key) or []
    return int(values[info.rank]) if len(values) == info.world_size else 0


def _restore_schedule(tr: "Trainer", saved: dict, step: int) -> None:
    """Load the schedule; if ``train.steps`` changed, recompute the one-cycle for the new length."""
    fresh_total = tr.scheduler.total_steps
    if saved.get("total_steps") == fresh_total:
        tr.scheduler.load_state_dict(saved)
        return
    tr.logger.warning(
        f"train.steps changed since the checkpoint: one-cycle schedule recomputed for "
        f"{tr.cfg.train.steps} steps, continuing at step {step}"
    )
    tr.scheduler.last_epoch = step - 1
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)
        tr.scheduler.step()  # sets the lr of step ``step`` on the new schedule


def frozen_weight_sources(model: nn.Module) -> dict[str, dict[str, str]]:
    """Module name -> {path, sha256} of the local file each frozen part was loaded from (any
    module with a ``weights_source()`` method that returns one, e.g. the VFM encoder's VDA)."""
    return {name: src for name, m in model.named_modules()
            if callable(getattr(m, "weights_source", None)) and (src := m.weights_source())}


def save_training_checkpoint(tr: "Trainer", state: TrainState) -> None:
    """Write ``step_XXXXXX.pt`` and ``last.pt`` (rank 0), prune to ``keep_last``; all ranks wait."""
    rng_states = gather_objects(capture_rng_state(), tr.info)
    counts = gather_objects((state.clips_read, state.replaced_total), tr.info)
    barrier(tr.info)
    if tr.info.is_main:
        payload = {
            "config": OmegaConf.to_container(tr.cfg, resolve=True),
            "model": tr.bare_model.state_dict(),
            "optimizer": tr.optimizer.state_dict(),
            # Callables (the anneal function in older torch) are rebuilt by the constructor.
            "scheduler": {k: v for k, v in tr.scheduler.state_dict().items() if not callable(v)},
            "scaler": tr.scaler.state_dict() if tr.scaler is not None else None,
            "step": state.step,
            "data_position": {"epoch": state.epoch, "index": state.index},
            "rng": rng_states[0],
            "rng_per_rank": rng_states,
            "world_size": tr.info.world_size,
            "nonfinite_streak": state.nonfinite_streak,
            "nonfinite_total": state.nonfinite_total,
            "nonfinite_grad_total": state.nonfinite_grad_total,
            "amp_skipped_total": state.amp_skipped_total,
            "validated_step": state.validated_step,
            "clips_read_per_rank": [c for c, _ in counts],
            "replaced_per_rank": [r for _, r in counts],
            "alpha_grad_signs": state.alpha_grad_signs,
            "frozen_weights": frozen_weight_sources(tr.bare_model),
            "weight_average": tr.average.state_dict() if tr.average is not None else None,
        }
        ckpt_dir = tr.checkpoint_dir
        # last.pt first: resume reads it, so a kill between the two writes loses nothing.
        save_checkpoint(ckpt_dir / "last.pt", payload)
        if tr.cfg.train.keep_last > 0:
            _keep_copy(ckpt_dir / "last.pt", ckpt_dir / f"step_{state.step:06d}.pt", payload)
            _prune(ckpt_dir, tr.cfg.train.keep_last)
        tr.logger.info(f"saved checkpoint at step {state.step} to {ckpt_dir / 'last.pt'}")
    barrier(tr.info)


def _keep_copy(last: Path, target: Path, payload: dict) -> None:
    """``target`` = the checkpoint just written, as an atomic hard link (a second write if the
    file system has no links). The next save replaces ``last`` by a new file, not in place."""
    tmp = target.with_name(f".{target.name}.link.tmp")
    tmp.unlink(missing_ok=True)
    try:
        os.link(last, tmp)
    except OSError:
        save_checkpoint(target, payload)
        return
    os.replace(tmp, target)


def _prune(ckpt_dir: Path, keep_last: int) -> None:
    """Delete all but the newest ``keep_last`` step files (by step number, not file name)."""
    steps = sorted(
        (int(m.group(1)), p) for p in ckpt_dir.iterdir() if (m := _STEP_FILE.match(p.name))
    )
    for _, path in steps[:-keep_last]:
        path.unlink(missing_ok=True)


def capture_rng_state() -> dict[str, Any]:
    """Python, NumPy, torch CPU and (if CUDA is in use) current-GPU RNG states, checkpointable.

    NumPy's array state is stored as a tensor so the checkpoint loads with ``weights_only``.
    """
    np_state = np.random.get_state()
    state: dict[str, Any] = {
        "python": _to_lists(random.getstate()),
        "numpy": {
            "kind": np_state[0],
            "keys": torch.from_numpy(np_state[1].astype(np.int64)),
            "pos": int(np_state[2]),
            "has_gauss": int(np_state[3]),
            "cached_gaussian": float(np_state[4]),
        },
        "torch": torch.get_rng_state(),
    }
    if torch.cuda.is_available() and torch.cuda.is_initialized():
        # This process's device only: touching every visible GPU would open a context on each.
        state["cuda"] = torch.cuda.get_rng_state()
    return state


def restore_rng_state(state: Mapping[str, Any]) -> None:
    """Inverse of :func:`capture_rng_state`; the CUDA state goes to the current device."""
    random.setstate(_to_tuples(state["python"]))
    npst = state["numpy"]
    keys = npst["keys"].numpy().astype(np.uint32)
    np.random.set_state(
        (npst["kind"], keys, npst["pos"], npst["has_gauss"], npst["cached_gaussian"])
    )
    torch.set_rng_state(state["torch"].cpu())
    cuda_state: Optional[torch.Tensor] = state.get("cuda")
    if isinstance(cuda_state, torch.Tensor) and torch.cuda.is_available():
        torch.cuda.set_rng_state(cuda_state.cpu())


def _to_lists(value: Any) -> Any:
    if isinstance(value, (tuple, list)):
        return [_to_lists(v) for v in value]
    return value


def _to_tuples(value: Any) -> Any:
    if isinstance(value, list):
        return tuple(_to_tuples(v) for v in value)
    return value


__all__ = [
    "TrainState",
    "capture_rng_state",
    "restore_rng_state",
    "restore_training_state",
    "save_training_checkpoint",
]
