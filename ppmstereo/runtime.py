"""Process-wide CPU float settings shared by training, evaluation and the demo.

Denormal floats (|x| < 1.2e-38) take a slow microcode path on x86 CPUs, 10-100x slower per
operation. A network's activations and gradients drift into that range as it trains: measured on
this project's 2-core CPU, one training step of the tiny preset took 1.06 s with freshly
initialised weights and 2.13 s with the weights of step 100 of ``python train.py``, and 1.17 s
with those weights once denormals were flushed to zero. Flushing changes results only below 1.2e-38 and is as
deterministic as not flushing. GPUs flush in their own kernels; the setting is CPU-only.
"""

from __future__ import annotations

from contextlib import contextmanager
from typing import Iterator

import torch

_depth = 0  # open flush_denormals blocks that turned flushing on (PyTorch has no getter)


@contextmanager
def flush_denormals(enabled: bool = True) -> Iterator[bool]:
    """Flush CPU denormals to zero inside the block (PyTorch's default, off, is restored after).

    Yields whether flushing is in effect (False when disabled or unsupported by the CPU).
    """
    global _depth
    active = bool(enabled) and (_depth > 0 or torch.set_flush_denormal(True))
    _depth += int(active)
    try:
        yield active
    finally:
        _depth -= int(active)
        if active and _depth == 0:  # a nested block (evaluation inside a run) keeps the outer's
            torch.set_flush_denormal(False)


__all__ = ["flush_denormals"]
