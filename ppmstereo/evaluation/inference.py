"""Inference wrappers around the core model: padding and windows over time.

The model itself sees clips whose sides are multiples of 32; :class:`InputPadder` pads and
unpads. Long videos run in overlapping windows (:func:`window_plan`, :func:`windowed_inference`,
docs/protocol.md) or, optionally, in consecutive windows that carry the memory state
(:func:`streaming_plan`, :func:`streaming_inference`). What is carried is re-indexed onto the
next window's frames (:func:`carry_memory_states`): an entry about frame g of the video still
refers to frame g, and entries about frames the next window does not hold are dropped.
:func:`predict_clip` is the one padded forward pass both use, for callers that feed frames
lazily (``scripts/demo.py``).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Callable, Optional, Sequence

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from ppmstereo.contract import DIVISOR
from ppmstereo.runtime import AMP_MODES, autocast


class InputPadder:
    """Replicate-pad the last two dims to multiples of ``divis_by``, centred; undo with ``unpad``.

    Centred like DynamicStereo's ``InputPadder`` in its default ("sintel") mode: of the padding
    along an axis, ``pad // 2`` goes before (top / left) and the rest after (bottom / right).
    Padding uses edge replication, so padded pixels look like the border. ``padding`` holds
    ``(left, right, top, bottom)``.

    Args:
        shape: shape of the tensors to pad, ``(..., H, W)``.
        divis_by: the multiple (:data:`ppmstereo.contract.DIVISOR`, what every network takes).
    """

    def __init__(self, shape: Sequence[int], divis_by: int = DIVISOR) -> None:
        if len(shape) < 2 or divis_by < 1:
            raise ValueError(f"need a shape (..., H, W) and divis_by >= 1, got {shape}, {divis_by}")
        self.height, self.width = int(shape[-2]), int(shape[-1])
        pad_h = (-self.height) % divis_by
        pad_w = (-self.width) % divis_by
        # F.pad order: (left, right, top, bottom)
        self.padding = (pad_w // 2, pad_w - pad_w // 2, pad_h // 2, pad_h - pad_h // 2)

    @property
    def padded_shape(self) -> tuple[int, int]:
        left, right, top, bottom = self.padding
        return self.height + top + bottom, self.width + left + right

    def pad(self, *tensors: Tensor) -> list[Tensor]:
        """Pad each ``(..., H, W)`` tensor to ``(..., H', W')``."""
        out = []
        for x in tensors:
            if tuple(x.shape[-2:]) != (self.height, self.width):
                raise ValueError(
                    f"InputPadder built for (H, W)=({self.height}, {self.width}), got {tuple(x.shape)}"
                )
            lead = x.shape[:-2]
            flat = x.reshape(-1, 1, self.height, self.width)
            padded = F.pad(flat, self.padding, mode="replicate")
            out.append(padded.reshape(*lead, *padded.shape[-2:]))
        return out

    def unpad(self, x: Tensor) -> Tensor:
        """Crop a padded ``(..., H', W')`` tensor back to ``(..., H, W)``."""
        left, _, top, _ = self.padding
        if tuple(x.shape[-2:]) != self.padded_shape:
            raise ValueError(f"unpad expects (..., {self.padded_shape}), got {tuple(x.shape)}")
        return x[..., top : top + self.height, left : left + self.width]


@dataclass(frozen=True)
class Window:
    """One inference window over frames ``[start, end)`` whose predictions for
    ``[keep_start, keep_end)`` (global frame indices) are kept."""

    start: int
    end: int
    keep_start: int
    keep_end: int


def resolve_stride(kernel_size: int, stride: Optional[int]) -> int:
    """``stride`` or its default ``kernel_size // 2``, validated against ``kernel_size``."""
    if kernel_size < 1:
        raise ValueError(f"kernel_size must be >= 1, got {kernel_size}")
    stride = kernel_size // 2 if stride is None else stride
    stride = max(stride, 1)
    if not 1 <= stride <= kernel_size:
        raise ValueError(f"stride must be in [1, kernel_size={kernel_size}], got {stride}")
    return stride


from ppmstereo.spec.choices import WINDOW_MODES  # noqa: E402,F401  (one table of every config choice)


def window_plan(
    num_frames: int, kernel_size: int = 20, stride: Optional[int] = None, mode: str = "released"
) -> list[Window]:
    """The windows of :func:`windowed_inference` and which frames each one keeps.

    With ``k = kernel_size``, ``s = stride`` and margin ``h = (k - s) // 2``:

    * ``T < k`` (and ``T == k`` in ``mode="single_at_kernel"``): one window over the whole clip
      keeps every frame.
    * otherwise: full windows start at ``0, s, 2s, ..., j_max * s`` with
      ``j_max = (T - k) // s`` (the last start whose window still fits). The first keeps
      ``[0, s + h)``, every later full window its centre ``[j s + h, j s + h + s)``. If frames are
      left after the last full window's kept range, one final window starts at
      ``(j_max + 1) * s``, ends at ``T`` (it is shorter than ``k``) and keeps the rest, from
      ``(j_max + 1) * s + h`` to ``T``.

    ``mode="released"`` (default) is the released ``forward_batch_test`` of both networks for
    every ``T`` and every even ``k`` at the default ``s = k // 2``: for ``k = 20`` the first window
    keeps [0, 15), middle windows their centre 10 frames, the last (partial, 10-20 frames) window
    the rest, and a clip of exactly ``k`` frames runs [0, 20) keeping [0, 15) and [10, 20) keeping
    [15, 20), as the releases do (Sintel's ``ambush_6`` has 20 frames). ``single_at_kernel`` (ours)
    runs that clip as one window. Where the releases fail, this plan does not copy them: for an odd
    ``k`` their slices ``[s // 2 : -s // 2]`` keep ``s + 1`` frames of each middle window, so frames
    are predicted twice and the output is longer than the clip; DynamicStereo's (which has no
    single-pass branch) drops frames of clips shorter than ``k``. Here every frame is kept once.

    Returns:
        Windows in order; their kept ranges tile ``[0, T)`` exactly once.
    """
    if num_frames < 1:
        raise ValueError(f"need at least one frame, got {num_frames}")
    if mode not in WINDOW_MODES:
        raise ValueError(f"window mode must be one of {WINDOW_MODES}, got {mode!r}")
    s = resolve_stride(kernel_size, stride)
    k = kernel_size
    if num_frames < k or (num_frames == k and mode == "single_at_kernel"):
        return [Window(0, num_frames, 0, num_frames)]
    h = (k - s) // 2
    windows = []
    last_full = (num_frames - k) // s
    kept_to = 0
    for j in range(last_full + 1):
        start = j * s
        keep_end = min(start + h + s, num_frames)
        windows.append(Window(start, start + k, kept_to, keep_end))
        kept_to = keep_end
    if kept_to < num_frames:
        start = (last_full + 1) * s
        windows.append(Window(start, num_frames, kept_to, num_frames))
    return windows


def _model_device(model: nn.Module, fallback: torch.device) -> torch.device:
    for param in model.parameters():
        return param.device
    return fallback


def check_video_pair(left: Tensor, right: Tensor) -> None:
    """Raise ``ValueError`` naming the shapes unless ``left``/``right`` are equal ``(T, 3, H, W)``."""
    if left.dim() != 4 or left.shape[1] != 3:
        raise ValueError(f"left must be (T, 3, H, W), got {tuple(left.shape)}")
    if left.shape != right.shape:
        raise ValueError(
            f"left and right videos differ in size: {tuple(left.shape)} vs {tuple(right.shape)}"
        )


def _run_clip(
    model: nn.Module,
    left: Tensor,
    right: Tensor,
    iters: int,
    amp: str,
    device: torch.device,
    **kwargs: Any,
) -> tuple[Tensor, Any]:
    """One padded forward pass over a clip ``(t, 3, H, W)`` -> ``((t, 1, H, W) float32, output)``."""
    padder = InputPadder(left.shape)
    lp, rp = padder.pad(left.to(device), right.to(device))
    with autocast(device, amp):
        out = model(lp[None], rp[None], iters=iters, **kwargs)
    disparity = out.disparity[0].float()
    return padder.unpad(disparity).to(left.device), out


@dataclass
class ClipPrediction:
    """What :func:`predict_clip` returns for one clip of ``t`` frames.

    Attributes:
        disparity: ``(t, 1, H, W)`` float32, pixels, on the input's device.
        confidence: ``(t, 1, H, W)`` float32 in (0, 1), the final prediction's confidence when
            the model's output carries one (``out.confidence``), else None.
        memory_states: the model's final memory states (one per scale), or None.
    """

    disparity: Tensor
    confidence: Optional[Tensor]
    memory_states: Optional[list[Any]]


def _final_confidence(out: Any, padder: InputPadder, device: torch.device) -> Optional[Tensor]:
    """The final prediction's confidence map of a model output, unpadded, or None.

    Read from ``out.confidence`` ``(1, t, 1, H', W')`` when the model gives it (at eval too),
    else from the last of the training-mode ``out.confidences``.
    """
    conf = getattr(out, "confidence", None)
    if conf is None:
        maps = getattr(out, "confidences", None)
        conf = maps[-1] if maps else None
    if not isinstance(conf, Tensor):
        return None
    conf = conf[0].float()
    if tuple(conf.shape[-2:]) != padder.padded_shape:
        return None  # not at full resolution: not a per-pixel map of this clip
    return padder.unpad(conf).to(device)


def predict_clip(
    model: nn.Module,
    left: Tensor,
    right: Tensor,
    iters: int = 20,
    amp: str = "none",
    memory_states: Optional[Sequence[Any]] = None,
) -> ClipPrediction:
    """One padded forward pass over a clip, as every window of :func:`windowed_inference` runs.

    Args:
        model: the stereo-video model (put in eval mode here); its device runs the pass.
        left, right: ``(t, 3, H, W)`` float in [0, 255], any ``H, W``.
        iters: refinement iterations N.
        amp: ``"none"``, ``"bf16"`` or ``"fp16"`` (CUDA only).
        memory_states: states to continue from (already fitted to this clip, see
            :func:`carry_memory_states`); None starts a fresh memory.

    Returns:
        :class:`ClipPrediction` with ``(t, 1, H, W)`` tensors on ``left``'s device.
    """
    check_video_pair(left, right)
    device = _model_device(model, left.device)
    model.eval()
    kwargs = {} if memory_states is None else {"memory_states": list(memory_states)}
    with torch.no_grad():
        disp, out = _run_clip(model, left, right, iters, amp, device, **kwargs)
        padder = InputPadder(left.shape)
        confidence = _final_confidence(out, padder, left.device)
    states = getattr(out, "memory_states", None)
    return ClipPrediction(disp, confidence, list(states) if states else None)


def windowed_inference(
    model: nn.Module,
    left: Tensor,
    right: Tensor,
    kernel_size: int = 20,
    stride: Optional[int] = None,
    iters: int = 20,
    amp: str = "none",
    windows: str = "released",
) -> Tensor:
    """Disparity of a whole stereo video through overlapping windows (docs/protocol.md).

    Each window of :func:`window_plan` is padded to a multiple of 32 (:class:`InputPadder`),
    run as ``model(left[None], right[None], iters=iters).disparity[0]`` under ``torch.no_grad``
    with the model in eval mode, unpadded, and its kept frames are written out. No memory is
    carried across windows (as in the released code).

    Args:
        model: the stereo-video model; its device is used for the forward passes.
        left, right: ``(T, 3, H, W)`` float in [0, 255], any ``H, W``.
        kernel_size, stride: window length and step (``stride=None`` means ``kernel_size // 2``).
        iters: refinement iterations (N = 20 at test time).
        amp: ``"none"`` (fp32), ``"bf16"`` or ``"fp16"`` (CUDA only) autocast.
        windows: :func:`window_plan`'s ``mode`` (``released``: as the released code).

    Returns:
        ``(T, 1, H, W)`` float32 on ``left``'s device, one prediction per input frame.
    """
    return _windowed(model, left, right, kernel_size, stride, iters, amp, windows, record=False)[0]


def windowed_inference_with_states(
    model: nn.Module,
    left: Tensor,
    right: Tensor,
    kernel_size: int = 20,
    stride: Optional[int] = None,
    iters: int = 20,
    amp: str = "none",
    windows: str = "released",
) -> tuple[Tensor, list[tuple[Window, list[Any]]]]:
    """:func:`windowed_inference` that also returns what the memory did: each window runs with
    fresh states that record the read-out diagnostics (``model.init_memory_states(stats=True)``;
    the predictions are the same) and comes back as ``(window, final memory states)``."""
    return _windowed(model, left, right, kernel_size, stride, iters, amp, windows, record=True)


def _windowed(model: nn.Module, left: Tensor, right: Tensor, kernel_size: int, stride: Optional[int],
              iters: int, amp: str, windows: str, record: bool) -> tuple[Tensor, list[tuple[Window, list[Any]]]]:
    check_video_pair(left, right)
    num_frames, _, height, width = left.shape
    device = _model_device(model, left.device)
    model.eval()
    out = torch.empty(num_frames, 1, height, width, dtype=torch.float32, device=left.device)
    record = record and hasattr(model, "init_memory_states")
    states: list[tuple[Window, list[Any]]] = []
    with torch.no_grad():
        for win in window_plan(num_frames, kernel_size, stride, windows):
            kwargs = {"memory_states": model.init_memory_states(1, win.end - win.start, device, stats=True)} if record else {}
            disp, res = _run_clip(
                model, left[win.start : win.end], right[win.start : win.end], iters, amp, device, **kwargs
            )
            out[win.keep_start : win.keep_end] = disp[win.keep_start - win.start : win.keep_end - win.start]
            if record:
                states.append((win, list(getattr(res, "memory_states", None) or [])))
    return out, states


def streaming_plan(num_frames: int, kernel_size: int = 20, stride: Optional[int] = None) -> list[Window]:
    """The windows of :func:`streaming_inference`: each keeps only frames not predicted yet.

    With ``k = kernel_size`` and ``s = stride`` (default ``k``: consecutive windows share no
    frame): the first window is ``[0, k)`` and keeps all of it; window ``j >= 1`` ends at
    ``e_j = min(k + j s, T)``, starts at ``e_j - k`` and keeps ``[e_{j-1}, e_j)``, its newest
    frames, each predicted with at least ``k - s`` earlier frames in its window. Every window has
    ``k`` frames (``T`` if ``T < k``): the last one is ``[T - k, T)``. For ``s = k`` this is
    ``[0, k), [k, 2k), ...`` with a last window that overlaps its predecessor.

    Returns:
        Windows in order; their kept ranges tile ``[0, T)`` exactly once.
    """
    if num_frames < 1:
        raise ValueError(f"need at least one frame, got {num_frames}")
    if kernel_size < 1:
        raise ValueError(f"kernel_size must be >= 1, got {kernel_size}")
    s = kernel_size if stride is None else stride
    if not 1 <= s <= kernel_size:
        raise ValueError(f"stride must be in [1, kernel_size={kernel_size}], got {s}")
    if num_frames <= kernel_size:
        return [Window(0, num_frames, 0, num_frames)]
    windows = [Window(0, kernel_size, 0, kernel_size)]
    while windows[-1].end < num_frames:
        prev_end = windows[-1].end
        end = min(prev_end + s, num_frames)
        windows.append(Window(end - kernel_size, end, prev_end, end))
    return windows


def carry_memory_states(
    states: Optional[Sequence[Any]], shift: int, frames: int
) -> Optional[list[Any]]:
    """Every scale's state fitted to the next window (:meth:`~ppmstereo.memory.MemoryState.carried`),
    or None when ``states`` is None or empty. ``shift = start_new - start_old``."""
    if not states:
        return None
    return [state.carried(shift, frames) for state in states]


def streaming_inference(
    model: nn.Module,
    left: Tensor,
    right: Tensor,
    kernel_size: int = 20,
    iters: int = 20,
    amp: str = "none",
    stride: Optional[int] = None,
) -> Tensor:
    """Disparity of a video in consecutive windows that carry the memory state.

    The windows are :func:`streaming_plan`'s (default stride ``k``: ``[0, k), [k, 2k), ...``,
    the last one ``[T - k, T)``). Each window after the first is called with
    ``memory_states=`` the previous window's final states fitted to it by
    :func:`carry_memory_states`: selection counts and bank statistics of the frames both windows
    hold move to those frames' new positions; what refers to frames that left the window is
    dropped. With ``stride == kernel_size`` consecutive windows share no frame (except the last
    one), so only the read-out counter carries over; ``stride < kernel_size`` carries the counts
    of the ``k - s`` shared frames. An option beyond the paper's protocol: no keys or values of
    past frames survive a window.

    Args:
        kernel_size: window length ``k``; stride: frames between window ends (default ``k``).
        Others: as :func:`windowed_inference`.
    Returns:
        ``(T, 1, H, W)`` float32 on ``left``'s device, one prediction per input frame.
    """
    check_video_pair(left, right)
    num_frames, _, height, width = left.shape
    plan = streaming_plan(num_frames, kernel_size, stride)
    out = torch.empty(num_frames, 1, height, width, dtype=torch.float32, device=left.device)
    states: Optional[list[Any]] = None
    prev_start = 0
    for win in plan:
        carried = carry_memory_states(states, win.start - prev_start, win.end - win.start)
        pred = predict_clip(
            model, left[win.start : win.end], right[win.start : win.end], iters, amp, carried
        )
        out[win.keep_start : win.keep_end] = pred.disparity[win.keep_start - win.start : win.keep_end - win.start]
        states, prev_start = pred.memory_states, win.start
    return out


Predictor = Callable[[Tensor, Tensor], Tensor]

__all__ = [
    "AMP_MODES",
    "ClipPrediction",
    "InputPadder",
    "Predictor",
    "Window",
    "carry_memory_states",
    "windowed_inference_with_states",
    "check_video_pair",
    "predict_clip",
    "resolve_stride",
    "WINDOW_MODES",
    "streaming_inference",
    "streaming_plan",
    "window_plan",
    "windowed_inference",
]
