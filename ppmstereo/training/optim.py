"""Optimizer and learning-rate schedule of the paper's recipe (AdamW + one-cycle)."""

from __future__ import annotations

from typing import Optional

import torch
from torch import nn
from torch.optim.lr_scheduler import OneCycleLR


def build_optimizer(
    model: nn.Module, lr: float = 3e-4, weight_decay: float = 1e-5, eps: float = 1e-8,
    fused: Optional[bool] = None,
) -> torch.optim.AdamW:
    """AdamW over the trainable parameters (frozen ones, e.g. a frozen ConvNeXt, are left out).

    ``fused``: None (default) takes PyTorch's fused AdamW when every parameter is on the CPU and
    PyTorch's own default elsewhere (a GPU run's optimizer is unchanged). On the CPU PyTorch's
    default is a Python loop over the tensors: the tiny preset's 1.46 M parameters took about
    10 ms a step that way and 2 ms fused (docs/benchmarks.md). Same update up to float rounding.
    """
    params = [p for p in model.parameters() if p.requires_grad]
    if not params:
        raise ValueError("the model has no trainable parameters")
    if fused is None:
        fused = all(p.device.type == "cpu" for p in params) or None
    return torch.optim.AdamW(params, lr=lr, weight_decay=weight_decay, eps=eps, fused=fused)


def build_scheduler(
    optimizer: torch.optim.Optimizer, max_lr: float, total_steps: int, pct_start: float = 0.01
) -> OneCycleLR:
    """One-cycle schedule with linear warm-up and linear decay, as RAFT-Stereo/DynamicStereo.

    The schedule is stepped once per training step (skipped non-finite steps included), so the
    learning rate is a function of the step number alone.
    """
    if total_steps < 1:
        raise ValueError(f"total_steps must be >= 1, got {total_steps}")
    return OneCycleLR(
        optimizer,
        max_lr=max_lr,
        # +1: OneCycleLR refuses a step past total_steps, and we step after every one of them.
        total_steps=total_steps + 1,
        pct_start=pct_start,
        anneal_strategy="linear",
        cycle_momentum=False,
    )


def build_grad_scaler(amp: str, device: torch.device) -> torch.amp.GradScaler | None:
    """A grad scaler for fp16 autocast; bf16 and fp32 need none."""
    if amp != "fp16":
        return None
    return torch.amp.GradScaler(device.type)

