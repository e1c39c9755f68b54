"""The embedded default: procedurally rendered stereo videos with exact sub-pixel disparity.

Scene model (all rendering is inverse mapping with ``cv2.remap``, so it is fast and exact):

- A **slanted background plane** ``d = d0 + bx·(x − W/2) + by·(y − H/2)`` and 2-5 **objects**
  (rotated super-ellipses, from ellipses to rounded boxes), each a slanted plane
  ``d = d0 + bx·(x − cx) + by·(y − cy)`` with its own multi-octave colour texture.
- Painter's order by disparity **per frame**, identical in both views, so the right view's
  occlusions are correct: the right pixel ``x'`` sees the surface point whose left coordinate
  solves ``x − d(x, y) = x'`` (closed form for a plane), and ``occlusion`` marks left pixels whose
  match ``x − d`` falls outside the right image or on another layer there.
- **Motion**: camera pan (parallax proportional to disparity) and forward/backward motion (all
  disparities and sizes scale together), objects translate, rotate and move in depth (disparity
  and size scale by the same factor), so the disparity changes over time.
- **Nuisances** (off with ``clean=True``): textureless objects and a flat background patch,
  Gaussian sensor noise per view and frame, per-frame brightness/contrast flicker with a per-view
  exposure mismatch, and degraded frames (defocus + strong noise, one frame in five by default;
  flagged per frame in the sample's ``degraded``). They make single frames ambiguous but the scene stays the same across
  frames, so they are recoverable over time.
- **Stereo dropout** (the memory probe, ``dropout_prob > 0``; off by default): a dropped frame's
  right view is replaced by a random permutation of its own pixels, so it keeps its colours but
  carries no stereo signal at all; the left view and the ground truth are kept, and the frame is
  flagged in ``dropout``. Its disparity can only come from the other frames. Frame 0 is never
  dropped and two drops never follow each other, so every dropped frame has a clean previous
  frame (the causal memory's source). Drops are drawn from a stream of their own:
  ``dropout_prob = 0`` renders exactly the clips of the default.

Disparity ranges scale with the width: at ``W = 128`` the background spans about 2-11 px and
objects about 8-30 px. Geometry and photometric nuisances draw from separate streams, so
``clean=True`` and ``clean=False`` render the same scene. Each clip is a pure function of
``(seed, split, index)``; the splits use disjoint seed streams.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Dict, List, Optional, Tuple

import cv2
import numpy as np

from ppmstereo.data.base import Augmentor, Clip, StereoVideoDataset

SPLITS = {"train": 0, "val": 1, "test": 2}
DEGRADED_FRAME_PROB = 0.2  # per frame: defocus + strong noise (see _add_photometric_nuisances)


def draw_dropout(rng: np.random.Generator, frames: int, prob: float) -> np.ndarray:
    """``(frames,)`` bool: each frame ``t >= 1`` dropped with probability ``prob``, unless frame
    ``t - 1`` was (drops never run consecutively; frame 0 is never dropped)."""
    draws = rng.random(frames) < prob
    flags = np.zeros(frames, bool)
    for t in range(1, frames):
        flags[t] = draws[t] and not flags[t - 1]
    return flags


def shuffle_pixels(image: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """``(H, W, 3)`` -> the same pixels in a random spatial order (colour histogram kept, no structure)."""
    h, w, c = image.shape
    flat = image.reshape(h * w, c)
    return flat[rng.permutation(h * w)].reshape(h, w, c)


def _octave_noise(
    rng: np.random.Generator, h: int, w: int, channels: int, finest: float, octaves: int, persistence: float
) -> np.ndarray:
    """Zero-mean, unit-std band-limited noise ``(h, w, channels)``; the finest cell is ``finest`` px."""
    out = np.zeros((h, w, channels), np.float32)
    amp, cell = 1.0, finest
    for _ in range(octaves):
        gh, gw = max(2, int(np.ceil(h / cell)) + 1), max(2, int(np.ceil(w / cell)) + 1)
        grid = rng.uniform(-1.0, 1.0, (gh, gw, channels)).astype(np.float32)
        up = cv2.resize(grid, (w, h), interpolation=cv2.INTER_CUBIC)
        out += amp * up.reshape(h, w, channels)
        amp *= persistence
        cell *= 2.0
    out -= out.mean(axis=(0, 1), keepdims=True)
    return out / (out.std() + 1e-6)


def _texture(rng: np.random.Generator, h: int, w: int) -> np.ndarray:
    """A colour texture ``(h, w, 3)`` float32 in [0, 255]: luminance detail + chroma blotches."""
    lum = _octave_noise(rng, h, w, 1, rng.uniform(2.0, 3.5), 4, rng.uniform(0.55, 0.9))
    chroma = _octave_noise(rng, h, w, 3, rng.uniform(6.0, 12.0), 3, 0.6)
    if rng.random() < 0.3:  # oriented stripes mixed into the noise: a little repetitive structure
        yy, xx = np.mgrid[0:h, 0:w].astype(np.float32)
        ang, freq = rng.uniform(0, np.pi), rng.uniform(0.06, 0.18)
        stripes = np.sin(2 * np.pi * freq * (xx * np.cos(ang) + yy * np.sin(ang)))
        lum = 0.6 * lum + 0.8 * stripes[:, :, None]
    base = rng.uniform(50.0, 205.0, 3).astype(np.float32)
    tex = base + rng.uniform(25.0, 45.0) * lum + rng.uniform(8.0, 25.0) * chroma
    return np.clip(tex, 0.0, 255.0).astype(np.float32)


@dataclass
class _Layer:
    """One planar textured layer; per-frame arrays have length T."""

    tex: np.ndarray  # (Ht, Wt, 3)
    cx: np.ndarray  # centre x (left image coords)
    cy: np.ndarray
    scale: np.ndarray  # image px per texture px
    angle: np.ndarray  # rotation (rad)
    d0: np.ndarray  # disparity at the centre
    bx: np.ndarray  # disparity slope per image px
    by: np.ndarray
    shape: Optional[Tuple[float, float, float]] = None  # super-ellipse (a, b, p) in texture px; None = plane


class SyntheticStereoVideo(StereoVideoDataset):
    """Procedural stereo videos (see the module docstring); no files needed.

    Args:
        split: ``train`` | ``val`` | ``test`` (disjoint seed streams).
        num_sequences: number of clips.
        num_frames: frames per clip ``T``.
        height, width: image size (the model wants multiples of 32; any size ≥ 16 renders).
        seed: base seed; clip ``i`` is a pure function of ``(seed, split, i)``.
        clean: turn every photometric nuisance off (textureless patches, noise, flicker).
        augmentor: optional training augmentation (see :mod:`ppmstereo.data.augment`).
        aug_seed: seed of the augmentation draws.
        degraded_prob: probability that a frame is degraded (defocus + strong noise).
        dropout_prob: probability that a frame ``t >= 1`` loses its stereo signal (right view
            pixel-shuffled), never two in a row (:func:`draw_dropout`).

    Sample: ``left``/``right`` ``(T, 3, H, W)``, ``disparity``/``valid``/``occlusion``
    ``(T, 1, H, W)``; valid is all True (the GT is exact everywhere, occluded pixels included);
    ``degraded`` ``(T,)`` bool, the degraded frames (all False with ``clean``); ``dropout``
    ``(T,)`` bool, the frames without stereo signal (only when ``dropout_prob > 0``).
    """

    dataset_name = "synthetic"

    def __init__(
        self,
        split: str,
        num_sequences: int,
        num_frames: int,
        height: int,
        width: int,
        seed: int = 0,
        clean: bool = False,
        augmentor: Optional[Augmentor] = None,
        aug_seed: int = 0,
        degraded_prob: float = DEGRADED_FRAME_PROB,
        dropout_prob: float = 0.0,
    ) -> None:
        super().__init__(augmentor=augmentor, seed=aug_seed)
        for name, prob in (("degraded_prob", degraded_prob), ("dropout_prob", dropout_prob)):
            if not 0.0 <= prob <= 1.0:
                raise ValueError(f"{name} must be in [0, 1], got {prob}")
        self.degraded_prob, self.dropout_prob = float(degraded_prob), float(dropout_prob)
        if split not in SPLITS:
            raise ValueError(f"synthetic split must be one of {sorted(SPLITS)}, got {split!r}")
        if num_sequences < 1 or num_frames < 1 or height < 16 or width < 16:
            raise ValueError(
                f"synthetic needs num_sequences>=1, num_frames>=1, height/width>=16; got "
                f"{num_sequences}, {num_frames}, {height}x{width}"
            )
        self.split, self.num_frames = split, int(num_frames)
        self.height, self.width = int(height), int(width)
        self.scene_seed, self.clean = int(seed), bool(clean)
        self.clips = [
            Clip(f"synthetic_{split}_{i:05d}", list(range(self.num_frames)), [None] * self.num_frames,
                 [None] * self.num_frames)
            for i in range(int(num_sequences))
        ]
        ys, xs = np.mgrid[0 : self.height, 0 : self.width].astype(np.float32)
        self._xs, self._ys = xs, ys

    # -- scene sampling -------------------------------------------------------------------------
    def _rngs(self, index: int) -> Tuple[np.random.Generator, np.random.Generator, np.random.Generator]:
        """Geometry, photometric nuisances and stereo dropout: three independent streams (a
        ``SeedSequence``'s first children do not depend on how many are spawned, so adding the
        third left the first two, and every clip of the default, unchanged)."""
        ss = np.random.SeedSequence([self.scene_seed, SPLITS[self.split], int(index)])
        return tuple(np.random.default_rng(child) for child in ss.spawn(3))  # type: ignore[return-value]

    def _sample_layers(self, rng: np.random.Generator) -> List[_Layer]:
        h, w, t = self.height, self.width, np.arange(self.num_frames, dtype=np.float64)
        dscale = w / 128.0  # disparity range follows the width
        tm = (self.num_frames - 1) / 2.0
        cam_pan = rng.uniform(-0.08, 0.08)  # px per frame per px of disparity (parallax)
        cam_tilt = rng.uniform(-0.02, 0.02)
        cam_fwd = np.exp(rng.uniform(-0.006, 0.012) * (t - tm))  # forward motion: all d scale

        # background plane (a "ground"-like vertical slope plus a little horizontal slant)
        bg_d0 = rng.uniform(4.0, 8.0) * dscale
        bg_bx, bg_by = rng.uniform(-0.015, 0.015), rng.uniform(0.0, 0.05)
        pad = int(2 * (w + 40 * dscale))
        bg = _Layer(
            tex=_texture(rng, 2 * h + pad // 2, pad),
            cx=w / 2.0 + cam_pan * bg_d0 * (t - tm),
            cy=h / 2.0 + cam_tilt * bg_d0 * (t - tm),
            scale=cam_fwd.copy(),
            angle=np.zeros_like(t),
            d0=bg_d0 * cam_fwd,
            bx=bg_bx * cam_fwd,
            by=bg_by * cam_fwd,
        )
        bg_max = (bg_d0 + abs(bg_bx) * w / 2 + bg_by * h / 2) * cam_fwd.max()

        layers = [bg]
        size = min(h, w)
        for _ in range(int(rng.integers(2, 6))):
            d0 = rng.uniform(bg_max + 2.0 * dscale, 30.0 * dscale)
            depth_rate = np.exp(rng.uniform(-0.02, 0.02) * (t - tm)) * cam_fwd
            d_t = np.clip(d0 * depth_rate, bg_max + 1.0, 32.0 * dscale)
            s_t = d_t / d0  # size follows disparity (same depth change)
            a, b = rng.uniform(0.1, 0.32) * size, rng.uniform(0.1, 0.32) * size
            vx, vy = rng.uniform(-2.0, 2.0) * dscale, rng.uniform(-0.8, 0.8) * dscale
            cx_mid, cy_mid = rng.uniform(0.1, 0.95) * w, rng.uniform(0.1, 0.9) * h
            tex_size = int(2 * max(a, b) + 8)
            layers.append(
                _Layer(
                    tex=_texture(rng, tex_size, tex_size),
                    cx=cx_mid + (vx + cam_pan * d0) * (t - tm),
                    cy=cy_mid + (vy + cam_tilt * d0) * (t - tm),
                    scale=s_t,
                    angle=rng.uniform(0, np.pi) + rng.uniform(-0.04, 0.04) * (t - tm),
                    d0=d_t,
                    bx=np.full_like(t, rng.uniform(-0.03, 0.03)),
                    by=np.full_like(t, rng.uniform(-0.03, 0.03)),
                    shape=(a, b, rng.uniform(1.5, 5.0)),
                )
            )
        return layers

    def _add_flat_patches(self, layers: List[_Layer], rng: np.random.Generator) -> None:
        """Textureless nuisance: some objects, and one background patch, become flat colour."""
        for layer in layers[1:]:
            if rng.random() < 0.5:
                mean = layer.tex.mean(axis=(0, 1), keepdims=True)
                layer.tex = (0.97 * mean + 0.03 * layer.tex).astype(np.float32)
        if rng.random() < 0.8:
            th, tw = layers[0].tex.shape[:2]
            ph, pw = int(rng.uniform(0.25, 0.5) * self.height), int(rng.uniform(0.25, 0.5) * self.width)
            y0 = th // 2 + int(rng.uniform(-0.4, 0.1) * self.height)
            x0 = tw // 2 + int(rng.uniform(-0.4, 0.2) * self.width)
            patch = layers[0].tex[y0 : y0 + ph, x0 : x0 + pw]
            patch[...] = patch.mean(axis=(0, 1), keepdims=True)

    # -- rendering ------------------------------------------------------------------------------
    def _render_layer(
        self, layer: _Layer, t: int, view_x: np.ndarray
    ) -> Tuple[np.ndarray, Optional[np.ndarray], np.ndarray]:
        """Texture, coverage mask and disparity of one layer at left-view coordinates ``view_x``."""
        ys = self._ys
        cx, cy, s, ang = layer.cx[t], layer.cy[t], layer.scale[t], layer.angle[t]
        dx, dy = (view_x - cx) / s, (ys - cy) / s
        ca, sa = np.cos(ang), np.sin(ang)
        u = (ca * dx + sa * dy).astype(np.float32)
        v = (-sa * dx + ca * dy).astype(np.float32)
        th, tw = layer.tex.shape[:2]
        img = cv2.remap(layer.tex, u + tw / 2.0, v + th / 2.0, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REFLECT_101)
        mask = None
        if layer.shape is not None:
            a, b, p = layer.shape
            mask = (np.abs(u / a) ** p + np.abs(v / b) ** p) <= 1.0
        disp = (layer.d0[t] + layer.bx[t] * (view_x - cx) + layer.by[t] * (ys - cy)).astype(np.float32)
        return img, mask, disp

    def render(self, index: int) -> Dict[str, np.ndarray]:
        """Clip ``index`` as numpy: ``left``/``right`` ``(T, H, W, 3)`` float32, ``disparity``,
        ``valid``, ``occlusion`` ``(T, H, W)``, ``degraded`` ``(T,)`` bool (and ``dropout`` ``(T,)``
        bool when ``dropout_prob > 0``)."""
        if not 0 <= index < len(self):
            raise IndexError(f"synthetic index {index} out of range [0, {len(self)})")
        geo, nui, drop_rng = self._rngs(index)
        layers = self._sample_layers(geo)
        if not self.clean:
            self._add_flat_patches(layers, nui)
        T, H, W = self.num_frames, self.height, self.width
        left = np.empty((T, H, W, 3), np.float32)
        right = np.empty((T, H, W, 3), np.float32)
        disp = np.empty((T, H, W), np.float32)
        occ = np.empty((T, H, W), bool)
        xs, ys = self._xs, self._ys
        rows = np.arange(H)[:, None]
        for t in range(T):
            order = np.argsort([layer.d0[t] for layer in layers], kind="stable")  # far to near
            lid = np.zeros((H, W), np.int16)
            rid = np.zeros((H, W), np.int16)
            for li in order:
                layer = layers[li]
                img, mask, d = self._render_layer(layer, t, xs)
                if mask is None:
                    left[t], disp[t] = img, d
                    lid[:] = li
                else:
                    left[t][mask], disp[t][mask], lid[mask] = img[mask], d[mask], li
                # right pixel x' sees the point with left x solving x - d(x, y) = x' (a plane)
                bx, by = layer.bx[t], layer.by[t]
                x_left = (xs + layer.d0[t] - bx * layer.cx[t] + by * (ys - layer.cy[t])) / (1.0 - bx)
                img_r, mask_r, _ = self._render_layer(layer, t, x_left.astype(np.float32))
                if mask_r is None:
                    right[t] = img_r
                    rid[:] = li
                else:
                    right[t][mask_r], rid[mask_r] = img_r[mask_r], li
            # occluded: the match x - d leaves the image, or either neighbour there is another layer
            xr = xs - disp[t]
            x0 = np.clip(np.floor(xr).astype(np.int64), 0, W - 1)
            x1 = np.clip(x0 + 1, 0, W - 1)
            occ[t] = (xr < 0) | (rid[rows, x0] != lid) | (rid[rows, x1] != lid)
        degraded = np.zeros(T, bool)
        if not self.clean:
            degraded = self._add_photometric_nuisances(left, right, nui)
        out = {"left": left, "right": right, "disparity": disp, "valid": np.ones_like(occ), "occlusion": occ,
               "degraded": degraded}
        if self.dropout_prob > 0:
            dropout = draw_dropout(drop_rng, T, self.dropout_prob)
            for t in np.flatnonzero(dropout):
                right[t] = shuffle_pixels(right[t], drop_rng)
            out["dropout"] = dropout
        return out

    def _add_photometric_nuisances(self, left: np.ndarray, right: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        """Flicker, per-view exposure mismatch, sensor noise and degraded frames, in place.

        ``left``/``right``: ``(T, H, W, 3)`` float32. A *degraded* frame (probability
        ``degraded_prob``, default ``DEGRADED_FRAME_PROB``, e.g. a low-light or compressed frame) is
        defocused in both views and gets strong extra noise: a per-frame matcher loses it, while the
        scene is the same as in its neighbours, so it is recoverable over time (what the memory is
        for, paper §1). Returns the ``(T,)`` bool flags of the degraded frames.
        """
        T = left.shape[0]
        gain = 1.0 + rng.uniform(-0.12, 0.12, T)  # flicker: one gain/bias per frame, both views
        bias = rng.uniform(-10.0, 10.0, T)
        degraded = rng.random(T) < self.degraded_prob
        blur = rng.uniform(0.8, 1.6, T)
        for view in (left, right):
            for t in np.flatnonzero(degraded):
                view[t] = cv2.GaussianBlur(view[t], (0, 0), float(blur[t]))
            view_gain = (gain * (1.0 + rng.uniform(-0.08, 0.08, T))).astype(np.float32)  # exposure mismatch
            view *= view_gain[:, None, None, None]
            view += (bias + rng.uniform(-5.0, 5.0, T)).astype(np.float32)[:, None, None, None]
            sigma = rng.uniform(2.0, 6.0) + degraded * rng.uniform(6.0, 12.0, T)
            view += rng.standard_normal(view.shape, dtype=np.float32) * sigma.astype(np.float32)[:, None, None, None]
        np.clip(left, 0, 255, out=left)
        np.clip(right, 0, 255, out=right)
        return degraded

    def load_arrays(self, index: int) -> Tuple[Dict[str, np.ndarray], Dict[str, Any]]:
        clip = self.clips[index]
        meta = {"dataset": self.dataset_name, "sequence": clip.sequence, "frames": list(clip.frames)}
        return self.render(index), meta


def export_split(
    out: str,
    layout: str,
    split: str = "test",
    num_sequences: int = 4,
    num_frames: int = 10,
    height: int = 64,
    width: int = 128,
    seed: int = 0,
) -> List[str]:
    """Write a synthetic split to disk in a real dataset's layout; returns the sequence names.

    The clean pass is the ``clean=True`` render, the final pass the same scenes with nuisances.

    - ``sceneflow``: ``<out>/FlyingThings3D/frames_{clean,final}pass/{TRAIN|TEST}/A/<NNNN>/{left,right}/
      <t:04d>.png`` and ``disparity/.../left/<t:04d>.pfm`` (``TRAIN`` for split train).
    - ``sintel``: ``<out>/training/{clean,final}_{left,right}/<scene>/frame_<t+1:04d>.png``,
      ``disparities/`` (Sintel PNG) and ``occlusions/`` (0/255).
    """
    from pathlib import Path

    from ppmstereo.data import io

    if layout not in ("sceneflow", "sintel"):
        raise ValueError(f"layout must be sceneflow or sintel, got {layout!r}")
    root = Path(out)
    passes = {
        p: SyntheticStereoVideo(split, num_sequences, num_frames, height, width, seed=seed, clean=(p == "clean"))
        for p in ("clean", "final")
    }
    names = []
    for i in range(num_sequences):
        name = f"{i:04d}" if layout == "sceneflow" else f"synthetic_{split}_{i:03d}"
        names.append(name)
        for pass_name, ds in passes.items():
            a = ds.render(i)
            for t in range(num_frames):
                if layout == "sceneflow":
                    seq = Path("FlyingThings3D/frames_{}pass".format(pass_name)) / ("TRAIN" if split == "train" else "TEST") / "A" / name
                    io.write_image(root / seq / "left" / f"{t:04d}.png", a["left"][t])
                    io.write_image(root / seq / "right" / f"{t:04d}.png", a["right"][t])
                    if pass_name == "clean":
                        disp = root / str(seq).replace(f"frames_{pass_name}pass", "disparity") / "left" / f"{t:04d}.pfm"
                        io.write_pfm(disp, a["disparity"][t])
                else:
                    frame = f"frame_{t + 1:04d}.png"
                    io.write_image(root / "training" / f"{pass_name}_left" / name / frame, a["left"][t])
                    io.write_image(root / "training" / f"{pass_name}_right" / name / frame, a["right"][t])
                    if pass_name == "clean":
                        io.write_sintel_disparity(root / "training" / "disparities" / name / frame, a["disparity"][t])
                        io.write_occlusion(root / "training" / "occlusions" / name / frame, a["occlusion"][t])
    return names
