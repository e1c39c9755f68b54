"""The run's weight average (``train.ema_decay``): started, restored and saved with the run.

The average itself is :class:`ppmstereo.weight_average.WeightAverage`; here is when a run starts
one (after the initial or ``train.init_weights`` weights are in) and how a resume gets it back.
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Any, Mapping, Optional

from ppmstereo.errors import UserError
from ppmstereo.weight_average import PAYLOAD_KEY, WeightAverage

if TYPE_CHECKING:
    from ppmstereo.training.trainer import Trainer


def start_average(tr: "Trainer") -> Optional[WeightAverage]:
    """A fresh average of the model's current weights, or None when ``train.ema_decay`` is 0."""
    decay = float(tr.cfg.train.ema_decay)
    if decay == 0.0:
        return None
    try:
        return WeightAverage(tr.bare_model, decay)
    except ValueError as exc:  # the decay's range, checked where the average is made
        raise UserError(str(exc)) from None


def restore_average(tr: "Trainer", payload: Mapping[str, Any], path: Path) -> Optional[WeightAverage]:
    """The average saved in ``payload`` (bit-exact resume), a fresh one when the run had none
    (``train.ema_decay`` turned on at a resume the config check let through), or None."""
    average = start_average(tr)
    saved = payload.get(PAYLOAD_KEY)
    if average is None:
        if saved:
            tr.logger.warning(f"{path} holds a weight average; train.ema_decay=0 now, so it is dropped")
        return None
    if not saved:
        tr.logger.warning(f"{path} holds no weight average: it starts from the weights at step {payload['step']}")
        return average
    try:
        average.load_state_dict(saved)
    except ValueError as exc:
        raise UserError(f"checkpoint {path}: {exc}") from None
    if average.decay != float(tr.cfg.train.ema_decay):
        raise UserError(f"checkpoint {path}: its weight average has decay {average.decay}, "
                        f"train.ema_decay is {tr.cfg.train.ema_decay}")
    return average


__all__ = ["restore_average", "start_average"]
