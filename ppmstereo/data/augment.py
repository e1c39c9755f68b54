"""Training augmentation of stereo clips, following DynamicStereo's ``SequenceDispFlowAugmentor``.

Order: photometric (colour jitter, eraser) then spatial (scale/stretch, one crop per clip, right
view y-jitter). Every random draw comes from the ``np.random.Generator`` passed in, which the
dataset seeds per sample from ``(seed, epoch, index, repeat)``, so DataLoader workers are
deterministic.

- **Colour jitter**: brightness, contrast, saturation and hue factors applied in a random order.
  Symmetric (one draw for all frames of both views, the contrast mean taken over the whole
  clip, so the clip stays temporally consistent) unless, with ``asymmetric_prob``, every image
  gets its own draw.
- **Eraser**: per image with ``eraser_prob``, 1-2 rectangles. ``eraser_views``: ``both``
  (DynamicStereo and the PPMStereo release, each view of each frame drawn on its own; the paper
  follows DynamicStereo's augmentation) or ``right`` (ours, after RAFT-Stereo: erasing the right
  view simulates occlusions and missing matches, while erasing the left erases reference pixels
  whose ground truth is still supervised). ``eraser_fill``: ``first_left_mean`` (the releases:
  the mean colour of the clip's first left frame) or ``image_mean`` (ours: the erased image's). Rectangle sides are drawn in
  ``[lo, hi)`` px: ``eraser_size`` when given (DynamicStereo and the release: ``[50, 100]``
  whatever the crop), else 50-100 px at a 320-px crop height, scaled with ``min(crop)`` (ours,
  so that small CPU crops are not erased whole; identical to ``[50, 100]`` at the 320-px crops).
- **Scale**: ``s = 2^U(min_scale, max_scale)``; with ``stretch_prob`` each axis is further
  multiplied by ``2^U(−max_stretch, max_stretch)``; each axis is clipped so that the resized clip
  is at least ``crop + 8`` px. Images use bilinear ``cv2.resize``; disparity is multiplied by
  the x-scale and resized with a *masked* bilinear resize, ``resize(d·v)/resize(v)``, and a
  pixel stays valid only if every source pixel it interpolates from was valid, so invalid
  (zero) pixels never bleed into valid ones. The occlusion mask uses nearest neighbour and, after the crop, also marks pixels whose
  match falls left of the crop window.
- **Crop**: one window for all frames and both views; with ``yjitter`` the right view's window
  moves by an extra per-frame vertical offset in [−2, 2] px (imperfect rectification).
"""

from __future__ import annotations

from typing import Any, Dict, Optional, Sequence, Tuple

import cv2
import numpy as np

from ppmstereo.data.base import FRAME_FLAGS

Arrays = Dict[str, np.ndarray]
_LUMA = np.array([0.299, 0.587, 0.114], np.float32)
YJITTER_PX = 2
from ppmstereo.spec.choices import ERASER_VIEWS, ERASER_FILLS  # noqa: E402,F401  (one table of every config choice)
CROP_MARGIN = 8


class StereoVideoAugmentor:
    """Callable ``(arrays, rng) -> arrays`` on the numpy clip dict.

    Args:
        crop_size: output ``(H, W)``.
        min_scale, max_scale: log2 scale range; stretch_prob, max_stretch: per-axis stretch.
        brightness, contrast: factor ranges ``1 ± value``; saturation: ``[lo, hi]`` factor range;
        hue: shift range ``±hue`` in turns (0.5/π ≈ 0.159 as in DynamicStereo).
        asymmetric_prob: probability of independent jitter per image.
        eraser_prob: per-image probability of erasing rectangles (views: ``eraser_views``).
        eraser_size: ``[lo, hi)`` px of a rectangle side, or None (scaled with the crop).
        yjitter: per-frame vertical jitter of the right view.
        spatial, photometric: switch the groups off (tests, ablations).

    Input arrays: ``left``/``right`` ``(T, H, W, 3)`` in [0, 255]; optional ``disparity``
    ``(T, H, W)``, ``valid`` ``(T, H, W)`` bool, ``occlusion`` ``(T, H, W)`` bool.
    """

    def __init__(
        self,
        crop_size: Sequence[int] = (320, 512),
        min_scale: float = -0.2,
        max_scale: float = 0.4,
        stretch_prob: float = 0.8,
        max_stretch: float = 0.2,
        brightness: float = 0.4,
        contrast: float = 0.4,
        saturation: Sequence[float] = (0.0, 1.4),
        hue: float = 0.159,
        asymmetric_prob: float = 0.2,
        eraser_prob: float = 0.5,
        eraser_views: str = "right",
        eraser_fill: str = "image_mean",
        eraser_size: Optional[Sequence[int]] = None,
        yjitter: bool = True,
        spatial: bool = True,
        photometric: bool = True,
    ) -> None:
        if len(crop_size) != 2 or min(crop_size) < 1:
            raise ValueError(f"crop_size must be (H, W) > 0, got {crop_size}")
        self.crop = (int(crop_size[0]), int(crop_size[1]))
        self.min_scale, self.max_scale = float(min_scale), float(max_scale)
        self.stretch_prob, self.max_stretch = float(stretch_prob), float(max_stretch)
        self.brightness, self.contrast = float(brightness), float(contrast)
        self.saturation = (float(saturation[0]), float(saturation[1]))
        self.hue = float(hue)
        self.asymmetric_prob, self.eraser_prob = float(asymmetric_prob), float(eraser_prob)
        self.yjitter, self.spatial, self.photometric = bool(yjitter), bool(spatial), bool(photometric)
        if eraser_views not in ERASER_VIEWS:
            raise ValueError(f"data.augment.eraser_views must be one of {ERASER_VIEWS}, got {eraser_views!r}")
        if eraser_fill not in ERASER_FILLS:
            raise ValueError(f"data.augment.eraser_fill must be one of {ERASER_FILLS}, got {eraser_fill!r}")
        self.eraser_views, self.eraser_fill = eraser_views, eraser_fill
        if eraser_size is not None and not (len(eraser_size) == 2 and 1 <= int(eraser_size[0]) < int(eraser_size[1])):
            raise ValueError(f"data.augment.eraser_size must be [lo, hi) with 1 <= lo < hi, got {list(eraser_size)}")
        self.eraser_size = None if eraser_size is None else (int(eraser_size[0]), int(eraser_size[1]))

    @classmethod
    def from_config(cls, cfg: Any) -> "StereoVideoAugmentor":
        """Build from ``cfg.data.augment`` (:class:`ppmstereo.config.AugmentConfig`)."""
        return cls(
            crop_size=list(cfg.crop_size), min_scale=cfg.min_scale, max_scale=cfg.max_scale,
            stretch_prob=cfg.stretch_prob, max_stretch=cfg.max_stretch, brightness=cfg.brightness,
            contrast=cfg.contrast, saturation=list(cfg.saturation), hue=cfg.hue,
            asymmetric_prob=cfg.asymmetric_prob, eraser_prob=cfg.eraser_prob, eraser_views=cfg.eraser_views,
            eraser_fill=cfg.eraser_fill, yjitter=cfg.yjitter,
            eraser_size=None if cfg.eraser_size is None else list(cfg.eraser_size),
        )

    def __call__(self, arrays: Arrays, rng: np.random.Generator) -> Arrays:
        out = dict(arrays)
        out["left"] = np.asarray(arrays["left"], np.float32).copy()
        out["right"] = np.asarray(arrays["right"], np.float32).copy()
        if self.photometric:
            self._color_jitter(out, rng)
            self._erase(out, rng)
        if self.spatial:
            flags = {key: out[key] for key in FRAME_FLAGS if key in out}
            out = self._spatial(out, rng)
            out.update(flags)  # per-frame, not per-pixel: unchanged by the crop
        return out

    # -- photometric ----------------------------------------------------------------------------
    def _draw_jitter(self, rng: np.random.Generator) -> Tuple[np.ndarray, Tuple[float, float, float, float]]:
        order = rng.permutation(4)
        b = rng.uniform(max(0.0, 1 - self.brightness), 1 + self.brightness)
        c = rng.uniform(max(0.0, 1 - self.contrast), 1 + self.contrast)
        s = rng.uniform(*self.saturation)
        h = rng.uniform(-self.hue, self.hue)
        return order, (b, c, s, h)

    @staticmethod
    def _apply_jitter(images: np.ndarray, order: np.ndarray, params: Tuple[float, float, float, float]) -> np.ndarray:
        """Jitter ``(N, H, W, 3)`` in [0, 255] with one parameter set (contrast mean over all N)."""
        b, c, s, h = params
        x = images / 255.0
        for op in order:
            if op == 0:
                x = x * b
            elif op == 1:
                mean = float((x @ _LUMA).mean())
                x = (x - mean) * c + mean
            elif op == 2:
                grey = (x @ _LUMA)[..., None]
                x = grey + (x - grey) * s
            elif h != 0.0:
                x = np.clip(x, 0.0, 1.0).astype(np.float32)
                flat = x.reshape(-1, x.shape[-2], 3)
                hsv = cv2.cvtColor(np.ascontiguousarray(flat), cv2.COLOR_RGB2HSV)  # H in degrees
                hsv[..., 0] = np.mod(hsv[..., 0] + h * 360.0, 360.0)
                x = cv2.cvtColor(hsv, cv2.COLOR_HSV2RGB).reshape(x.shape)
            x = np.clip(x, 0.0, 1.0)
        return (x * 255.0).astype(np.float32)

    def _color_jitter(self, out: Arrays, rng: np.random.Generator) -> None:
        left, right = out["left"], out["right"]
        t = left.shape[0]
        if rng.random() < self.asymmetric_prob:
            for view in (left, right):
                for i in range(t):
                    view[i] = self._apply_jitter(view[i : i + 1], *self._draw_jitter(rng))[0]
        else:
            both = self._apply_jitter(np.concatenate([left, right]), *self._draw_jitter(rng))
            out["left"], out["right"] = both[:t], both[t:]

    def _erase(self, out: Arrays, rng: np.random.Generator) -> None:
        """Erase rectangles; frame by frame, left before right (the releases' loop order)."""
        views = ("left", "right") if self.eraser_views == "both" else ("right",)
        _, h, w, _ = out["right"].shape
        if self.eraser_size is not None:
            lo, hi = self.eraser_size
        else:
            unit = min(self.crop) / 320.0
            lo, hi = max(1, int(round(50 * unit))), max(2, int(round(100 * unit)))
        for i in range(out["right"].shape[0]):
            for view in views:
                image = out[view][i]
                if rng.random() >= self.eraser_prob:
                    continue
                # first_left_mean: taken at each erasure, so once the first left frame has been
                # erased its rectangles count in later fills, as in the releases
                source = out["left"][0] if self.eraser_fill == "first_left_mean" else image
                fill = source.reshape(-1, 3).mean(axis=0)
                for _ in range(int(rng.integers(1, 3))):
                    x0, y0 = int(rng.integers(0, w)), int(rng.integers(0, h))
                    dx, dy = int(rng.integers(lo, hi)), int(rng.integers(lo, hi))
                    image[y0 : y0 + dy, x0 : x0 + dx] = fill

    # -- spatial --------------------------------------------------------------------------------
    def _spatial(self, out: Arrays, rng: np.random.Generator) -> Arrays:
        t, h, w, _ = out["left"].shape
        ch, cw = self.crop
        scale = 2.0 ** rng.uniform(self.min_scale, self.max_scale)
        sx = sy = scale
        if rng.random() < self.stretch_prob:
            sx *= 2.0 ** rng.uniform(-self.max_stretch, self.max_stretch)
            sy *= 2.0 ** rng.uniform(-self.max_stretch, self.max_stretch)
        sx = max(sx, (cw + CROP_MARGIN) / w)
        sy = max(sy, (ch + CROP_MARGIN) / h)
        nw, nh = int(round(w * sx)), int(round(h * sy))
        sx, sy = nw / w, nh / h  # the scale actually applied

        def resize_images(x: np.ndarray) -> np.ndarray:
            return np.stack([cv2.resize(f, (nw, nh), interpolation=cv2.INTER_LINEAR) for f in x])

        res: Arrays = {"left": resize_images(out["left"]), "right": resize_images(out["right"])}
        if "disparity" in out:
            res["disparity"], res["valid"] = masked_resize(out["disparity"], out["valid"], (nh, nw))
            res["disparity"] *= np.float32(sx)
        if "occlusion" in out:
            res["occlusion"] = np.stack(
                [cv2.resize(o.astype(np.uint8), (nw, nh), interpolation=cv2.INTER_NEAREST) > 0 for o in out["occlusion"]]
            )

        margin = YJITTER_PX if self.yjitter else 0
        y_lo, y_hi = margin, max(margin, nh - ch - margin)
        y0 = int(rng.integers(y_lo, y_hi + 1))
        x0 = int(rng.integers(0, nw - cw + 1))
        crop: Arrays = {}
        for key, val in res.items():
            crop[key] = np.ascontiguousarray(val[:, y0 : y0 + ch, x0 : x0 + cw])
        if "occlusion" in crop and "disparity" in crop:
            # matches that fall left of the crop window are no longer visible in the right view
            xs = np.arange(cw, dtype=np.float32)[None, None, :]
            crop["occlusion"] |= crop["valid"] & (xs - crop["disparity"] < 0)
        if self.yjitter:
            dys = rng.integers(-YJITTER_PX, YJITTER_PX + 1, size=t)
            crop["right"] = np.stack(
                [res["right"][i, y0 + dy : y0 + dy + ch, x0 : x0 + cw] for i, dy in enumerate(dys)]
            )
        return crop


def masked_resize(disp: np.ndarray, valid: np.ndarray, size: Tuple[int, int]) -> Tuple[np.ndarray, np.ndarray]:
    """Bilinear resize of ``(T, H, W)`` disparity that ignores invalid pixels.

    Returns ``(disparity, valid)`` at ``size = (H', W')``; a pixel is valid only if all source
    pixels it interpolates from were valid (weight sum ≈ 1); invalid pixels are 0. Values are not
    scaled (the caller multiplies by the x-scale).
    """
    nh, nw = size
    d_out = np.empty((disp.shape[0], nh, nw), np.float32)
    v_out = np.empty((disp.shape[0], nh, nw), bool)
    for i in range(disp.shape[0]):
        v = valid[i].astype(np.float32)
        d = np.where(valid[i], disp[i], 0).astype(np.float32)
        num = cv2.resize(d * v, (nw, nh), interpolation=cv2.INTER_LINEAR)
        den = cv2.resize(v, (nw, nh), interpolation=cv2.INTER_LINEAR)
        ok = den > 1.0 - 1e-4
        v_out[i] = ok
        d_out[i] = np.where(ok, num / np.maximum(den, 1e-6), 0.0)
    return d_out, v_out
