"""Disparity of a stereo video read lazily, window by window, at the input resolution.

:func:`predict_video` reads frames from a :class:`~ppmstereo.demo.frames.StereoSource` only as
far as the current window needs, keeps at most one window of frames, runs each window through
:func:`ppmstereo.evaluation.inference.predict_clip` and yields every frame's prediction once, in
order, as soon as its window is done. So memory does not grow with the video's length.

- ``windowed``: :func:`~ppmstereo.evaluation.inference.window_plan`, the paper's protocol
  (windows of 20, stride 10, docs/protocol.md); the same numbers as
  :func:`~ppmstereo.evaluation.inference.windowed_inference` on the same frames.
- ``streaming``: :func:`~ppmstereo.evaluation.inference.streaming_plan` with the memory state
  carried (and re-indexed) from window to window, as
  :func:`~ppmstereo.evaluation.inference.streaming_inference`.

With ``max_res`` the frames are shrunk (area filter) so that their longest side is at most
``max_res``; the disparity is resized back (bilinear) and multiplied by ``W_in / W_proc``, so it is
in pixels of the input resolution.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Iterator, Optional

import cv2
import numpy as np
import torch
import torch.nn.functional as F
from torch import Tensor, nn

from ppmstereo.demo.errors import DemoError
from ppmstereo.demo.frames import StereoFrame, StereoSource
from ppmstereo.evaluation.inference import Window, carry_memory_states, predict_clip, streaming_plan, window_plan

MODES = ("windowed", "streaming")


@dataclass
class FramePrediction:
    """One frame's result at the input resolution.

    Attributes:
        frame: the input frame (its ``left`` view colours point clouds).
        disparity: ``(H, W)`` float32 pixels, positive: left pixel x matches right pixel x - d.
        confidence: ``(H, W)`` float32 in (0, 1) if the model gives one, else None.
    """

    frame: StereoFrame
    disparity: np.ndarray
    confidence: Optional[np.ndarray]


def processing_size(height: int, width: int, max_res: Optional[int]) -> tuple[int, int]:
    """``(h, w)`` with the longest side at most ``max_res`` and the aspect ratio kept."""
    if max_res is None or max(height, width) <= max_res:
        return height, width
    if max_res < 16:
        raise DemoError(f"--max-res must be at least 16 px, got {max_res}")
    scale = max_res / max(height, width)
    return max(1, round(height * scale)), max(1, round(width * scale))


def plan_windows(mode: str, num_frames: int, window: int, stride: Optional[int]) -> list[Window]:
    """The windows of ``mode``; ``stride=None``: ``window // 2`` (windowed) or ``window`` (streaming)."""
    if mode not in MODES:
        raise DemoError(f"--mode must be one of {MODES}, got {mode!r}")
    if window < 1 or (stride is not None and not 1 <= stride <= window):
        raise DemoError(f"need --window >= 1 and 1 <= --window-stride <= --window, got {window}, {stride}")
    if mode == "windowed":
        return window_plan(num_frames, window, stride)
    return streaming_plan(num_frames, window, stride)


def _to_tensor(img: np.ndarray, size: tuple[int, int]) -> Tensor:
    """RGB uint8 ``(H, W, 3)`` -> float ``(3, h, w)`` in [0, 255] at ``size``."""
    if img.shape[:2] != size:
        img = cv2.resize(img, (size[1], size[0]), interpolation=cv2.INTER_AREA)
    return torch.from_numpy(np.ascontiguousarray(img)).permute(2, 0, 1).float()


def _to_input_resolution(x: Tensor, size: tuple[int, int], scale_values: bool) -> np.ndarray:
    """``(1, h, w)`` -> ``(H, W)`` numpy; disparity values scale with the width ratio."""
    if tuple(x.shape[-2:]) != size:
        ratio = size[1] / x.shape[-1]
        x = F.interpolate(x[None], size=size, mode="bilinear", align_corners=False)[0]
        if scale_values:
            x = x * ratio
    return x[0].float().cpu().numpy()


def predict_video(
    model: nn.Module,
    source: StereoSource,
    *,
    mode: str = "windowed",
    window: int = 20,
    stride: Optional[int] = None,
    iters: int = 20,
    amp: str = "none",
    max_res: Optional[int] = None,
) -> Iterator[FramePrediction]:
    """Yield one :class:`FramePrediction` per selected frame, in order (see the module docstring).

    Args:
        model: the stereo-video model, on its device.
        source: the frames; read once, lazily.
        mode: ``windowed`` | ``streaming``. window, stride: window length and step.
        iters: refinement iterations N. amp: ``none`` | ``bf16`` | ``fp16``.
        max_res: longest processed side (None: the input resolution).
    """
    plan = plan_windows(mode, source.num_frames, window, stride)
    size = source.size
    proc = processing_size(*size, max_res)
    frames = iter(source)
    buffer: dict[int, tuple[StereoFrame, Tensor, Tensor]] = {}
    read = 0
    states: Optional[list[Any]] = None
    prev_start = 0
    for win in plan:
        for i in [i for i in buffer if i < win.start]:
            del buffer[i]  # frames no later window needs
        while read < win.end:
            frame = next(frames, None)
            if frame is None:
                raise DemoError(f"{source.name}: only {read} of {source.num_frames} frames could be read")
            buffer[frame.index] = (frame, _to_tensor(frame.left, proc), _to_tensor(frame.right, proc))
            frame.right = np.empty((0, 0, 3), np.uint8)  # only the left view is needed later
            read += 1
        left = torch.stack([buffer[i][1] for i in range(win.start, win.end)])
        right = torch.stack([buffer[i][2] for i in range(win.start, win.end)])
        carried = None
        if mode == "streaming":
            carried = carry_memory_states(states, win.start - prev_start, win.end - win.start)
        pred = predict_clip(model, left, right, iters, amp, carried)
        states, prev_start = pred.memory_states, win.start
        for i in range(win.keep_start, win.keep_end):
            j = i - win.start
            conf = None if pred.confidence is None else _to_input_resolution(pred.confidence[j], size, False)
            yield FramePrediction(buffer[i][0], _to_input_resolution(pred.disparity[j], size, True), conf)


__all__ = ["MODES", "FramePrediction", "plan_windows", "predict_video", "processing_size"]
