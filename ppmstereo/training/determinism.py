"""Seeds and deterministic kernels of a training run (bit-exact resume on CPU: loop.py)."""

from __future__ import annotations

import random

import numpy as np
import torch
from omegaconf import DictConfig


def seed_everything(seed: int) -> None:
    """Seed Python, NumPy and torch (all devices). Called once, from :func:`run_training`."""
    random.seed(seed)
    np.random.seed(seed)
    torch.manual_seed(seed)


def configure_determinism(cfg: DictConfig, device: torch.device) -> tuple[bool, bool, bool]:
    """Deterministic kernels on CPU always, on CUDA if ``train.deterministic``; else cuDNN autotuning.

    On CPU with more than one thread, ``index_put_(accumulate=True)`` -- the backward of advanced
    indexing, e.g. the memory read-out's gather of the picked frames -- adds with parallel atomic
    float adds, whose order depends on thread timing: at 2 threads two 8-step runs differed by
    ~5e-4 in the weights. PyTorch's deterministic mode makes it add serially, which measured no
    slower (the atomic adds contend). On CUDA deterministic kernels cost speed, so they stay opt-in
    there; otherwise cuDNN autotunes (the crops have a fixed size).

    Returns:
        The previous ``(deterministic, warn_only, cudnn.benchmark)``, for :func:`restore_determinism`.
    """
    previous = (
        torch.are_deterministic_algorithms_enabled(),
        torch.is_deterministic_algorithms_warn_only_enabled(),
        torch.backends.cudnn.benchmark,
    )
    if cfg.train.deterministic or device.type == "cpu":
        torch.use_deterministic_algorithms(True, warn_only=True)
        torch.backends.cudnn.benchmark = False
    elif device.type == "cuda":
        torch.backends.cudnn.benchmark = True
    return previous


def restore_determinism(previous: tuple[bool, bool, bool]) -> None:
    """Undo :func:`configure_determinism` (the settings are process-wide)."""
    enabled, warn_only, benchmark = previous
    torch.use_deterministic_algorithms(enabled, warn_only=warn_only)
    torch.backends.cudnn.benchmark = benchmark
