"""Estimate the memory of one training step (or one evaluation window) without running it.

The model, its optimizer and the inputs are built under ``FakeTensorMode``: every tensor has
its shape, dtype and strides but no storage, so a paper-size step is traced in minutes on any
CPU without allocating its gigabytes. ``StorageTracker`` (a dispatch mode) sees every storage
the step creates, rounds it up to 512 B as the CUDA caching allocator does, and drops it when
its last tensor dies; the peak of the live total is kept with its breakdown into parameters,
gradients, optimizer state, activations (forward storages still alive: kept for backward, or
in flight) and backward temporaries. PyTorch's own ``MemTracker`` gives the same totals but
visits every module at every op, which made a tiny step take four minutes.

Two training steps are traced (AdamW allocates its state in the first), each as the training
loop takes it: forward under autocast, the sequence loss, backward, gradient clipping, the
optimizer step, ``zero_grad(set_to_none=True)``. What is added analytically: DistributedDataParallel's
gradient buckets (one copy of the trainable parameters' gradients, PyTorch's default
``gradient_as_bucket_view=False``). What is not counted (docs/benchmarks.md): cuDNN / cuBLAS
workspaces, the caching allocator's fragmentation and reserve, the CUDA context (about
0.5 GB), NCCL buffers, and the differences between CPU and CUDA autocast (the trace runs CPU
autocast, whose op lists differ slightly from CUDA's).
"""

from __future__ import annotations

import weakref
from dataclasses import asdict, dataclass
from typing import Any, Iterable, Optional

import torch
from torch import nn
from torch.utils._python_dispatch import TorchDispatchMode
from torch.utils._pytree import tree_flatten

MIB = 2**20
BLOCK = 512  # the CUDA caching allocator's rounding
CATEGORIES = ("parameters", "gradients", "optimizer", "activations", "temporaries")


@dataclass
class MemoryEstimate:
    """Peak memory of a traced step, in MiB, with its breakdown at the moment of the peak."""

    peak_mib: float  # every tracked storage at the peak (the sum of the five categories)
    parameters_mib: float  # parameters and buffers
    gradients_mib: float
    optimizer_mib: float  # AdamW's state (and its step's temporaries if the peak is in the step)
    activations_mib: float
    temporaries_mib: float  # created in backward, not gradients
    ddp_buckets_mib: float  # analytic: 0 without DDP
    total_mib: float  # peak + DDP buckets

    def as_dict(self) -> dict[str, float]:
        return asdict(self)


def _rounded(nbytes: int) -> int:
    return -(-nbytes // BLOCK) * BLOCK


class StorageTracker(TorchDispatchMode):
    """Live bytes per category of every storage created under it; the peak and its breakdown.

    ``phase`` names the category given to storages that ops create from now on
    (``activations`` in forward, ``temporaries`` in backward, ``optimizer`` in its step); ``adopt``
    moves existing tensors' storages into a category (parameters, gradients, optimizer state).
    """

    def __init__(self) -> None:
        super().__init__()
        self.phase = "activations"
        self.live = {name: 0 for name in CATEGORIES}
        self.peak = 0
        self.peak_live = dict(self.live)
        self._entries: dict[int, list] = {}  # id(storage) -> [bytes, category]

    def _note(self, storage: Any, category: str) -> None:
        key = id(storage)
        entry = self._entries.get(key)
        if entry is not None:  # known: re-tag
            self.live[entry[1]] -= entry[0]
            entry[1] = category
            self.live[category] += entry[0]
            return
        nbytes = _rounded(storage.nbytes())
        self._entries[key] = [nbytes, category]
        self.live[category] += nbytes
        weakref.finalize(storage, self._free, key)
        total = sum(self.live.values())
        if total > self.peak:
            self.peak, self.peak_live = total, dict(self.live)

    def _free(self, key: int) -> None:
        nbytes, category = self._entries.pop(key)
        self.live[category] -= nbytes

    def adopt(self, tensors: Iterable[torch.Tensor], category: str) -> None:
        for t in tensors:
            if isinstance(t, torch.Tensor):
                self._note(t.untyped_storage(), category)

    def __torch_dispatch__(self, func, types, args=(), kwargs=None):  # noqa: ANN001
        out = func(*args, **(kwargs or {}))
        for t in tree_flatten(out)[0]:
            if isinstance(t, torch.Tensor) and id(t.untyped_storage()) not in self._entries:
                self._note(t.untyped_storage(), self.phase)
        return out

    def estimate(self, ddp_bytes: int = 0) -> MemoryEstimate:
        parts = {f"{name}_mib": self.peak_live[name] / MIB for name in CATEGORIES}
        peak, ddp = self.peak / MIB, ddp_bytes / MIB
        return MemoryEstimate(peak_mib=peak, ddp_buckets_mib=ddp, total_mib=peak + ddp, **parts)


def _trainable_bytes(model: nn.Module) -> int:
    return sum(p.numel() * p.element_size() for p in model.parameters() if p.requires_grad)


def random_clip(batch: int, frames: int, height: int, width: int) -> tuple[torch.Tensor, ...]:
    """``left``, ``right`` ``(B, T, 3, H, W)``, ``gt``, ``valid`` ``(B, T, 1, H, W)``, random
    (fake under ``FakeTensorMode``)."""
    left = torch.rand(batch, frames, 3, height, width) * 255
    right = torch.rand(batch, frames, 3, height, width) * 255
    gt = torch.rand(batch, frames, 1, height, width) * 64
    return left, right, gt, torch.ones_like(gt)


def training_parts(cfg: Any) -> tuple[nn.Module, torch.optim.Optimizer, nn.Module]:
    """The model (train mode), AdamW and the loss, built as the training loop builds them."""
    from ppmstereo.losses import build_loss
    from ppmstereo.networks import build_model
    from ppmstereo.training.optim import build_optimizer

    model = build_model(cfg.model).train()
    model.activation_checkpointing = bool(cfg.train.activation_checkpointing)
    # fused=False: the traced step is a GPU's, whose AdamW is PyTorch's default, not the CPU's fused one
    optimizer = build_optimizer(model, cfg.train.lr, cfg.train.weight_decay, cfg.train.eps, fused=False)
    return model, optimizer, build_loss(cfg.loss)


def take_training_steps(
    model: nn.Module, optimizer: torch.optim.Optimizer, loss_fn: nn.Module, cfg: Any,
    clip: tuple[torch.Tensor, ...], amp: str, tracker: Optional[StorageTracker] = None, steps: int = 2,
) -> None:
    """``steps`` training steps on CPU as the loop takes them (forward under autocast, loss,
    backward, clipping, AdamW, ``zero_grad(set_to_none=True)``); the second holds AdamW's state.

    With ``tracker`` (already entered) each phase tags the storages it creates.
    """
    from ppmstereo.runtime import autocast

    def phase(name: str) -> None:
        if tracker is not None:
            tracker.phase = name

    left, right, gt, valid = clip
    trainable = [p for p in model.parameters() if p.requires_grad]
    for _ in range(steps):
        phase("activations")
        with autocast(torch.device("cpu"), amp, option="amp"):
            out = model(left, right, iters=cfg.model.train_iters)
        loss, _ = loss_fn(out.predictions, out.confidences, gt, valid)
        phase("temporaries")
        loss.backward()
        del out, loss
        if cfg.train.clip_grad > 0:
            nn.utils.clip_grad_norm_(trainable, cfg.train.clip_grad)
        phase("optimizer")  # AdamW's state and the step's own temporaries
        optimizer.step()
        if tracker is not None:
            tracker.adopt(tree_flatten(list(optimizer.state.values()))[0], "optimizer")
        optimizer.zero_grad(set_to_none=True)


def estimate_training_step(
    cfg: Any, height: int, width: int, frames: int, batch: int = 1, amp: str = "bf16", ddp: bool = True
) -> MemoryEstimate:
    """Peak memory of one training step of ``cfg.model`` on ``batch`` clips of ``frames`` frames.

    Args:
        cfg: a full config (``model``, ``loss`` and ``train`` sections; ``train.lr`` etc. are used
            as the training loop uses them, ``model.train_iters`` iterations).
        amp: ``none`` (fp32) or ``bf16`` (CPU autocast stands in for CUDA's).
        ddp: add DistributedDataParallel's gradient buckets.
    """
    from torch._subclasses.fake_tensor import FakeTensorMode

    with FakeTensorMode():
        model, optimizer, loss_fn = training_parts(cfg)
        clip = random_clip(batch, frames, height, width)
        tracker = StorageTracker()
        tracker.adopt([*model.parameters(), *model.buffers()], "parameters")
        for p in model.parameters():  # a gradient is tagged the moment it is accumulated
            if p.requires_grad:
                p.register_post_accumulate_grad_hook(lambda q: tracker.adopt([q.grad], "gradients"))
        with tracker:
            take_training_steps(model, optimizer, loss_fn, cfg, clip, amp, tracker)
        return tracker.estimate(_trainable_bytes(model) if ddp else 0)


def estimate_inference_window(
    cfg: Any, height: int, width: int, frames: int, amp: str = "none", iters: int | None = None
) -> MemoryEstimate:
    """Peak memory of one evaluation window: ``frames`` frames at ``height`` x ``width``, no grad.

    The window is padded to a multiple of 32 as the evaluator pads it (720 -> 736).
    """
    from torch._subclasses.fake_tensor import FakeTensorMode

    from ppmstereo.evaluation.inference import InputPadder
    from ppmstereo.networks import build_model
    from ppmstereo.runtime import autocast

    iters = cfg.model.test_iters if iters is None else iters
    height, width = InputPadder((height, width)).padded_shape
    with FakeTensorMode():
        model = build_model(cfg.model).eval()
        left, right, _, _ = random_clip(1, frames, height, width)
        tracker = StorageTracker()
        tracker.adopt([*model.parameters(), *model.buffers()], "parameters")
        with tracker, torch.no_grad(), autocast(torch.device("cpu"), amp, option="amp"):
            model(left, right, iters=iters)
        return tracker.estimate()


__all__ = [
    "MemoryEstimate", "StorageTracker", "estimate_inference_window", "estimate_training_step", "random_clip",
    "take_training_steps", "training_parts",
]
