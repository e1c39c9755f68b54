"""OpenCV StereoSGBM as a classical per-frame baseline, wrapped to the video interface.

``SGBMBaseline(...)(left, right)`` maps ``(T, 3, H, W)`` videos to ``(T, 1, H, W)`` disparity,
like :func:`ppmstereo.evaluation.inference.windowed_inference`, so the evaluator runs it through
the same code path as the model. Two settings:

* **fair** (``fair=True``): both views are padded on the left by ``num_disparities`` replicated
  columns before matching and the padding is cropped afterwards, so SGBM also returns values in
  the image's leftmost ``num_disparities`` columns (which it otherwise marks invalid). Remaining
  holes (invalid matches, speckle-filtered regions) are filled along the row with the *smaller*
  of the nearest valid disparities to the left and to the right (the farther surface: holes are
  mostly occlusions, which belong to the background; KITTI's devkit interpolates the same way);
  a hole touching the row's start or end takes the single neighbour it has, and a row with no
  valid pixel becomes 0. Every pixel then has a prediction, as for a learned model.
* **plain** (``fair=False``): raw SGBM output, invalid pixels set to 0.

OpenCV returns fixed-point disparities (x16); both settings divide by 16.
"""

from __future__ import annotations

import cv2
import numpy as np
import torch
from torch import Tensor

from ppmstereo.evaluation.inference import check_video_pair


class SGBMBaseline:
    """Per-frame OpenCV StereoSGBM on a stereo video.

    Args:
        num_disparities: disparity search range; rounded up to a multiple of 16 (OpenCV needs it).
        block_size: odd matching block size.
        fair: the fair setting (left-border padding and row-wise hole filling) or plain SGBM.
        uniqueness_ratio, speckle_window, speckle_range, disp12_max_diff: OpenCV's filters, at
            the values OpenCV's own stereo_match sample uses.
    """

    def __init__(
        self,
        num_disparities: int = 64,
        block_size: int = 5,
        fair: bool = True,
        uniqueness_ratio: int = 10,
        speckle_window: int = 100,
        speckle_range: int = 2,
        disp12_max_diff: int = 1,
    ) -> None:
        if num_disparities < 1:
            raise ValueError(f"num_disparities must be >= 1, got {num_disparities}")
        if block_size < 1 or block_size % 2 == 0:
            raise ValueError(f"block_size must be odd and >= 1, got {block_size}")
        self.num_disparities = int(-(-num_disparities // 16) * 16)
        self.block_size = block_size
        self.fair = fair
        channels = 3
        self._matcher = cv2.StereoSGBM_create(
            minDisparity=0,
            numDisparities=self.num_disparities,
            blockSize=block_size,
            # Smoothness penalties as recommended in OpenCV's docs: 8 and 32 * channels * bs^2.
            P1=8 * channels * block_size**2,
            P2=32 * channels * block_size**2,
            disp12MaxDiff=disp12_max_diff,
            preFilterCap=63,
            uniquenessRatio=uniqueness_ratio,
            speckleWindowSize=speckle_window,
            speckleRange=speckle_range,
            mode=cv2.STEREO_SGBM_MODE_SGBM_3WAY,
        )

    def __call__(self, left: Tensor, right: Tensor) -> Tensor:
        """``(T, 3, H, W)`` float [0, 255] views -> ``(T, 1, H, W)`` float32 disparity (pixels)."""
        check_video_pair(left, right)
        frames = [self.frame(l, r) for l, r in zip(left, right)]
        return torch.from_numpy(np.stack(frames)[:, None]).to(left.device)

    def frame(self, left: Tensor, right: Tensor) -> np.ndarray:
        """One ``(3, H, W)`` pair -> ``(H, W)`` float32 disparity."""
        lft, rgt = _to_uint8_hwc(left), _to_uint8_hwc(right)
        pad = self.num_disparities if self.fair else 0
        if pad:
            lft = cv2.copyMakeBorder(lft, 0, 0, pad, 0, cv2.BORDER_REPLICATE)
            rgt = cv2.copyMakeBorder(rgt, 0, 0, pad, 0, cv2.BORDER_REPLICATE)
        raw = self._matcher.compute(lft, rgt)[:, pad:]
        # Invalid pixels come back as (minDisparity - 1) * 16 = -16.
        valid = raw >= 0
        disp = np.where(valid, raw.astype(np.float32) / 16.0, 0.0).astype(np.float32)
        return fill_row_holes(disp, valid) if self.fair else disp


def _to_uint8_hwc(image: Tensor) -> np.ndarray:
    """``(3, H, W)`` float [0, 255] -> contiguous ``(H, W, 3)`` uint8."""
    if image.dim() != 3 or image.shape[0] != 3:
        raise ValueError(f"expected a (3, H, W) image, got {tuple(image.shape)}")
    array = image.detach().float().clamp(0, 255).round().to(torch.uint8).permute(1, 2, 0)
    return np.ascontiguousarray(array.cpu().numpy())


def fill_row_holes(disp: np.ndarray, valid: np.ndarray) -> np.ndarray:
    """Fill invalid pixels along each row with the smaller nearest valid neighbour.

    Args:
        disp: ``(H, W)`` disparity.
        valid: ``(H, W)`` bool.

    Returns:
        ``(H, W)`` float32; a hole with valid pixels on both sides gets the minimum of the two
        nearest, one with a single side that side's value; rows with no valid pixel are 0.
    """
    height, width = disp.shape
    cols = np.broadcast_to(np.arange(width), (height, width))
    # index of the nearest valid pixel at or left of each column (-1 = none)
    left_idx = np.maximum.accumulate(np.where(valid, cols, -1), axis=1)
    # index of the nearest valid pixel at or right of each column (width = none)
    right_idx = np.minimum.accumulate(np.where(valid, cols, width)[:, ::-1], axis=1)[:, ::-1]
    rows = np.arange(height)[:, None]
    left_val = np.where(left_idx >= 0, disp[rows, np.clip(left_idx, 0, width - 1)], np.inf)
    right_val = np.where(right_idx < width, disp[rows, np.clip(right_idx, 0, width - 1)], np.inf)
    filled = np.minimum(left_val, right_val)
    filled = np.where(np.isfinite(filled), filled, 0.0)
    return np.where(valid, disp, filled).astype(np.float32)


__all__ = ["SGBMBaseline", "fill_row_holes"]
