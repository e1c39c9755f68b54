"""Does the data ask for the memory? The sign of α's gradient, counted at every applied step.

The read-out enters as ``F_agg = F_cost + α · read-out`` (paper §3.5) with α initialised at 0.
AdamW moves α by about the learning rate per step when its gradient keeps one sign, and hardly at
all when the sign flips at random, so the *sign consistency* ``|#positive − #negative| / #steps``
says whether training consistently wants more (or less) of the read-out: about
``sqrt(2 / (π n))`` for random signs over ``n`` steps, 1 for a gradient that never changes sign.
The counts live in the training state and in every checkpoint (``alpha_grad_signs``).
"""

from __future__ import annotations

from typing import Any

import torch
from torch import nn


def alpha_parameters(model: nn.Module) -> dict[str, nn.Parameter]:
    """``{scale name: α}`` of the memories that have a read-out gain (none for ``policy: none``)."""
    from ppmstereo.model import SCALE_NAMES

    memories = getattr(model, "memories", None) or []
    return {name: m.alpha for name, m in zip(SCALE_NAMES, memories) if isinstance(getattr(m, "alpha", None), nn.Parameter)}


def count_alpha_signs(model: nn.Module, counts: dict[str, list[int]]) -> None:
    """Add this step's gradient sign of every α to ``counts[scale] = [#positive, #negative, #zero]``
    (in place; call after the backward pass, before the gradients are cleared)."""
    alphas = alpha_parameters(model)
    if not alphas:
        return
    # One transfer for every scale: on CUDA each read of a gradient is a host sync.
    values = torch.stack([a.grad.detach().sum() if a.grad is not None else a.detach().new_zeros(())
                          for a in alphas.values()]).tolist()
    for name, value in zip(alphas, values):
        row = counts.setdefault(name, [0, 0, 0])
        row[0 if value > 0 else 1 if value < 0 else 2] += 1


def sign_consistency(counts: dict[str, Any]) -> dict[str, dict[str, float]]:
    """Per scale: ``steps``, ``positive`` fraction and ``consistency`` = |#pos − #neg| / #steps."""
    out = {}
    for name, (pos, neg, zero) in counts.items():
        steps = pos + neg + zero
        if steps:
            out[name] = {"steps": float(steps), "positive": pos / steps, "consistency": abs(pos - neg) / steps}
    return out


__all__ = ["alpha_parameters", "count_alpha_signs", "sign_consistency"]
