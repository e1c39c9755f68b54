"""What a training step writes: averaged metrics, lr and throughput every ``train.log_every``
steps, the memory's read-out diagnostics and the image summary."""

from __future__ import annotations

from typing import TYPE_CHECKING, Any, Optional

import torch
from torch import nn

from ppmstereo.state_dict import unwrap_model
from ppmstereo.training.checkpoint import TrainState
from ppmstereo.training.distributed import mean_over_ranks
from ppmstereo.training.logging import visual_summary
from ppmstereo.training.resume_check import global_batch

if TYPE_CHECKING:  # the loop's bundle of model, config, logger (duck-typed here)
    from ppmstereo.training.trainer import Trainer


def log_step(
    tr: "Trainer", state: TrainState, metrics: dict, applied: bool, seconds: float
) -> None:
    """Accumulate metrics; every ``log_every`` steps write averages, lr and throughput.

    The metrics stay tensors on the training device between logging steps (summed there), so a
    GPU step does not wait for the host; they are read once per logging step.
    """
    meter = tr.meter
    meter["seconds"] = meter.get("seconds", 0.0) + seconds
    meter["steps"] = meter.get("steps", 0) + 1
    if applied:
        meter["n"] = meter.get("n", 0) + 1
        sums = meter.setdefault("sums", {})
        for key, value in metrics.items():
            sums[key] = sums[key] + value if key in sums else value
    clips_per_s = global_batch(tr.cfg, tr.info.world_size) * meter["steps"] / max(meter["seconds"], 1e-9)
    if not is_log_step(tr, state.step):
        tr.logger.progress(1, {"clips/s": clips_per_s, **tr.last_logged})
        return
    sums = meter.get("sums", {})
    means = {k: float(v) / max(meter.get("n", 0), 1) for k, v in sorted(sums.items())}
    tr.last_logged = {"loss": means["loss"]} if "loss" in means else {}
    tr.logger.progress(1, {"clips/s": clips_per_s, **tr.last_logged})
    means = mean_over_ranks(means, tr.info)
    extra = {"lr": meter["lr"], "clips_per_s": clips_per_s,
             "nonfinite_total": float(state.nonfinite_total)}
    if tr.scaler is not None:
        extra["amp_skipped_total"] = float(state.amp_skipped_total)
    tr.logger.scalars(state.step, {**means, **extra}, "train")
    text = " ".join(f"{k}={v:.4g}" for k, v in {**means, **extra}.items())
    tr.logger.info(f"step {state.step}/{tr.cfg.train.steps} {text}")
    tr.meter = {}


def is_log_step(tr: "Trainer", step: int) -> bool:
    """Whether ``step`` (1-based) writes the log: every ``train.log_every`` steps and the last."""
    return step % max(tr.cfg.train.log_every, 1) == 0 or step == tr.cfg.train.steps


def stats_states(model: nn.Module, batch: int, frames: int, device: torch.device) -> Optional[list]:
    """Fresh per-scale memory states that record the read-out diagnostics, or None (a model
    without memories)."""
    bare = unwrap_model(model)
    if not hasattr(bare, "init_memory_states"):
        return None
    return bare.init_memory_states(batch, frames, device, stats=True)


def log_memory(tr: "Trainer", step: int, out: Any) -> None:
    """Per scale: alpha, attention entropy, read-out share, picks (``memory/<scale>/...``)."""
    from ppmstereo.memory.stats import flat_scalars, summarize_states
    from ppmstereo.model import SCALE_NAMES

    summary = summarize_states(getattr(out, "memory_states", None) or [], SCALE_NAMES)
    if not summary:
        return
    scalars = flat_scalars(summary, "memory")
    if tr.info.is_main:
        tr.logger.scalars(step, {k.split("/", 1)[1]: v for k, v in scalars.items()}, "memory")
        text = " ".join(
            f"{name}: a={v['alpha']:.4g} H={v['entropy']:.4f} share={v['share']:.3g}" for name, v in summary.items()
        )
        tr.logger.info(f"step {step} memory {text}")


def log_images(tr: "Trainer", step: int, batch: Any, out: Any) -> None:
    """Left, GT, prediction and confidence of the first clip's first frame."""
    if not tr.info.is_main:
        return
    conf = out.confidences[-1][0, 0] if getattr(out, "confidences", None) else None
    images = visual_summary(batch.left[0, 0], batch.disparity[0, 0], out.disparity[0, 0], conf)
    tr.logger.images(step, images, "train")
