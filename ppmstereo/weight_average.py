"""An exponential moving average of the trained weights (``train.ema_decay``; ours, not the paper's).

After every applied optimizer step, for every trainable parameter and floating-point buffer ``w``:

    avg <- decay * avg + (1 - decay) * w        (avg starts at the weights of the first step's start)

Frozen parameters (a frozen ConvNeXt, Video Depth Anything) never change, so they are not copied;
integer buffers are taken as they are. The average does not touch the training itself: the
weights, optimizer and data order of a run are bit-identical with it on or off. Training
checkpoints store it under ``weight_average``; validation during training, ``evaluate.py`` and the
demo use it in place of the raw weights when it is there (``eval.use_ema=false`` reads the raw
ones). Measured on the embedded default in docs/results.md.
"""

from __future__ import annotations

from contextlib import contextmanager
from typing import Any, Iterator, Mapping

import torch
from torch import Tensor, nn

PAYLOAD_KEY = "weight_average"


def averaged_names(model: nn.Module) -> list[str]:
    """The ``state_dict`` names the average covers: trainable parameters, then float buffers."""
    params = [name for name, p in model.named_parameters() if p.requires_grad]
    buffers = [name for name, b in model.named_buffers() if b.is_floating_point()]
    return params + buffers


class WeightAverage:
    """The moving average of ``model``'s trainable weights.

    Args:
        model: the bare (unwrapped) model; the average starts at its current weights.
        decay: in (0, 1); the average's horizon is about ``1 / (1 - decay)`` steps.
    """

    def __init__(self, model: nn.Module, decay: float) -> None:
        if not 0.0 < decay < 1.0:
            raise ValueError(f"train.ema_decay must be in (0, 1) (0 turns the average off), got {decay}")
        self.decay = float(decay)
        state = model.state_dict(keep_vars=True)
        self.names = averaged_names(model)
        self.weights = {name: state[name].detach().clone() for name in self.names}
        self.updates = 0

    def _pairs(self, model: nn.Module) -> tuple[list[Tensor], list[Tensor]]:
        state = model.state_dict(keep_vars=True)
        return [self.weights[n] for n in self.names], [state[n].detach() for n in self.names]

    @torch.no_grad()
    def update(self, model: nn.Module) -> None:
        """One step: ``avg += (1 - decay) * (w - avg)`` for every name (one fused call)."""
        averages, current = self._pairs(model)
        torch._foreach_lerp_(averages, current, 1.0 - self.decay)
        self.updates += 1

    def state_dict(self) -> dict[str, Any]:
        return {"decay": self.decay, "updates": self.updates, "weights": dict(self.weights)}

    def load_state_dict(self, state: Mapping[str, Any]) -> None:
        """Restore a saved average; names and shapes must be this model's."""
        weights = state["weights"]
        if list(weights) != self.names:
            missing = [n for n in self.names if n not in weights]
            extra = [n for n in weights if n not in self.weights]
            raise ValueError(f"the checkpoint's weight average does not cover this model's weights: "
                             f"missing {missing[:5]}, unexpected {extra[:5]} ({PAYLOAD_KEY})")
        for name, value in weights.items():
            if value.shape != self.weights[name].shape:
                raise ValueError(f"weight average {name}: shape {tuple(value.shape)} in the checkpoint, "
                                 f"{tuple(self.weights[name].shape)} in the model ({PAYLOAD_KEY})")
            self.weights[name].copy_(value)
        self.decay = float(state["decay"])
        self.updates = int(state["updates"])

    @contextmanager
    def swapped_in(self, model: nn.Module) -> Iterator[nn.Module]:
        """``model`` holds the average inside the block and its own weights, bit for bit, after."""
        averages, current = self._pairs(model)
        raw = [t.clone() for t in current]
        with torch.no_grad():
            torch._foreach_copy_(current, averages)
        try:
            yield model
        finally:
            with torch.no_grad():
                torch._foreach_copy_(current, raw)


def model_state(payload: Mapping[str, Any], use_average: bool = True) -> dict[str, Tensor]:
    """A checkpoint's weights for inference: ``model`` with the average's entries put in, when
    the checkpoint has one and ``use_average``; else ``model`` as saved."""
    state = dict(payload["model"])
    average = payload.get(PAYLOAD_KEY) if use_average else None
    if average:
        unknown = [n for n in average["weights"] if n not in state]
        if unknown:
            raise ValueError(f"the checkpoint's {PAYLOAD_KEY} names weights its model lacks: {unknown[:5]}")
        state.update(average["weights"])
    return state


__all__ = ["PAYLOAD_KEY", "WeightAverage", "averaged_names", "model_state"]
