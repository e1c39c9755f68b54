"""The evaluated model: its checkpoint found and read once, rebuilt from its stored config with the
given ``model.*`` keys applied (``model_keys.py``), and wrapped as a predictor of the evaluation's
loop (windowed, streaming, or windowed with the memory's read-out diagnostics)."""

from __future__ import annotations

from pathlib import Path
from typing import Any, Optional, Sequence

import torch
from omegaconf import DictConfig

from ppmstereo.errors import UserError
from ppmstereo.evaluation.inference import (
    Predictor,
    streaming_inference,
    windowed_inference,
    windowed_inference_with_states,
)
from ppmstereo.runtime import newest_checkpoint


def resolve_checkpoint(cfg: DictConfig) -> Path:
    """``cfg.checkpoint`` (which must exist) or, when unset, the newest run's ``last.pt``."""
    if cfg.checkpoint is None:
        return newest_checkpoint(cfg.run.dir)
    path = Path(cfg.checkpoint)
    if not path.is_file():
        raise UserError(f"checkpoint not found: {path}")
    return path


def load_evaluated_model(cfg: DictConfig, device: torch.device, checkpoint: Path, model_keys: Sequence[str] = (),
                         payload: Optional[dict] = None) -> tuple[torch.nn.Module, dict[str, Any]]:
    """The checkpoint's model, rebuilt from its stored config, with the given ``model.*`` keys
    applied (:mod:`ppmstereo.evaluation.model_keys`); returns it and the keys applied.
    ``payload``: the checkpoint already read (else it is read here)."""
    from ppmstereo.checkpoint import load_checkpoint
    from ppmstereo.evaluation.model_keys import apply_model_keys
    from ppmstereo.model_loading import model_from_payload

    payload = load_checkpoint(checkpoint) if payload is None else payload
    model, stored = model_from_payload(payload, checkpoint, device, use_average=cfg.eval.use_ema)
    return apply_model_keys(model, stored, cfg, model_keys, checkpoint, device)


def model_predictor(model: torch.nn.Module, ev: Any) -> Predictor:
    """The predictor of ``model`` under ``cfg.eval`` (``ev.inference``, ``ev.memory_stats``)."""
    if ev.inference == "streaming":
        return lambda left, right: streaming_inference(
            model, left, right, kernel_size=ev.kernel_size, iters=ev.iters, amp=ev.amp
        )
    if ev.memory_stats:
        return MemoryStatsPredictor(model, ev)
    return lambda left, right: windowed_inference(
        model, left, right, kernel_size=ev.kernel_size, stride=ev.stride, iters=ev.iters, amp=ev.amp,
        windows=ev.windows,
    )


class MemoryStatsPredictor:
    """Windowed inference that also records the memory's read-out diagnostics.

    The predictions are those of :func:`windowed_inference`; :meth:`pop_memory` returns the
    per-scale summary (``ppmstereo.memory.stats.summarize_states``, averaged over the windows) of
    the sequences predicted since the last call.
    """

    def __init__(self, model: torch.nn.Module, ev: Any) -> None:
        self.model, self.ev = model, ev
        self._windows: list = []

    def __call__(self, left: torch.Tensor, right: torch.Tensor) -> torch.Tensor:
        ev = self.ev
        disp, windows = windowed_inference_with_states(
            self.model, left, right, kernel_size=ev.kernel_size, stride=ev.stride, iters=ev.iters,
            amp=ev.amp, windows=ev.windows,
        )
        self._windows += windows
        return disp

    def pop_memory(self) -> dict[str, dict[str, float]]:
        from ppmstereo.memory.stats import mean_summaries, summarize_states
        from ppmstereo.model import SCALE_NAMES

        windows, self._windows = self._windows, []
        return mean_summaries([summarize_states(states, SCALE_NAMES) for _, states in windows])


__all__ = ["MemoryStatsPredictor", "load_evaluated_model", "model_predictor", "resolve_checkpoint"]
