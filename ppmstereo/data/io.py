"""File formats of the stereo datasets (docs/data.md), with readers and writers.

- PFM (SceneFlow disparity): header ``Pf`` (grey) / ``PF`` (colour), ``W H``, scale (negative =
  little-endian), float32 rows stored bottom-to-top.
- Sintel stereo disparity PNG: ``d = R·4 + G/2⁶ + B/2¹⁴``; occlusion PNG: non-zero = occluded.
- Dynamic Replica depth PNG: 16-bit samples whose bits are an IEEE binary16 float.
- Dynamic Replica index ``frame_annotations_<split>.jgz`` (gzip JSON list) and the conversion of
  its PyTorch3D NDC cameras to pixel intrinsics and the stereo baseline, without PyTorch3D
  (``shared/reference/dynamic_replica.md`` §3-4).

Readers return float32 numpy arrays ``(H, W)`` (images: uint8 ``(H, W, 3)`` RGB). A missing file
raises ``FileNotFoundError``; a corrupt or truncated one raises :class:`CorruptFileError`; both
name the path.
"""

from __future__ import annotations

import gzip
import json
import re
import warnings
from pathlib import Path
from typing import Any, BinaryIO, Dict, Iterator, List, Sequence, Tuple, Union

import cv2
import numpy as np

from ppmstereo.data.errors import CorruptFileError, DatasetFormatError

PathLike = Union[str, Path]


def _require(path: PathLike) -> Path:
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"file not found: {path}")
    return path


def _imread(path: PathLike) -> np.ndarray:
    path = _require(path)
    img = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if img is None:
        raise CorruptFileError(f"cannot decode image (corrupt or not an image): {path}")
    return img


def decode_image(path: PathLike) -> np.ndarray:
    """Any image as stored (8- or 16-bit, any channels): a full decode, for checking files."""
    return _imread(path)


# ---------------------------------------------------------------------------------------------
# Images
# ---------------------------------------------------------------------------------------------


def read_image(path: PathLike) -> np.ndarray:
    """An 8-bit image as RGB uint8 ``(H, W, 3)``: grey is replicated, alpha dropped."""
    img = _imread(path)
    if img.dtype != np.uint8:
        raise CorruptFileError(f"expected an 8-bit image, got {img.dtype}: {path}")
    if img.ndim == 2:
        return np.repeat(img[:, :, None], 3, axis=2)
    if img.shape[2] == 1:
        return np.repeat(img, 3, axis=2)
    return np.ascontiguousarray(img[:, :, 2::-1])  # BGR(A) -> RGB, alpha dropped


def write_image(path: PathLike, rgb: np.ndarray) -> None:
    """Write RGB uint8 ``(H, W, 3)`` (values are rounded and clipped to [0, 255])."""
    rgb = np.clip(np.rint(np.asarray(rgb, dtype=np.float32)), 0, 255).astype(np.uint8)
    _imwrite(path, np.ascontiguousarray(rgb[:, :, ::-1]))


def _imwrite(path: PathLike, img: np.ndarray) -> None:
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    if not cv2.imwrite(str(path), img):
        raise OSError(f"cannot write image: {path}")


# ---------------------------------------------------------------------------------------------
# PFM
# ---------------------------------------------------------------------------------------------


def read_pfm_header(f: BinaryIO, path: PathLike) -> tuple[int, int, int, float]:
    """Parse a PFM header from ``f`` (left just after it): ``(channels, width, height, scale)``.

    Raises:
        CorruptFileError: naming ``path``, for a wrong magic, size line or scale.
    """
    header = f.readline().rstrip()
    if header not in (b"PF", b"Pf"):
        raise CorruptFileError(f"not a PFM file (header {header[:8]!r}): {path}")
    dims = f.readline()
    match = re.match(rb"^\s*(\d+)\s+(\d+)\s*$", dims)
    if match is None:
        raise CorruptFileError(f"malformed PFM size line {dims[:32]!r}: {path}")
    try:
        scale = float(f.readline().strip())
    except ValueError:
        raise CorruptFileError(f"malformed PFM scale line: {path}") from None
    if scale == 0:
        raise CorruptFileError(f"PFM scale must be non-zero: {path}")
    return (3 if header == b"PF" else 1), int(match.group(1)), int(match.group(2)), scale


def read_pfm(path: PathLike) -> np.ndarray:
    """A PFM file as float32 ``(H, W)`` (``Pf``) or ``(H, W, 3)`` (``PF``), top row first."""
    path = _require(path)
    with open(path, "rb") as f:
        channels, width, height, scale = read_pfm_header(f, path)
        dtype = "<f4" if scale < 0 else ">f4"
        count = width * height * channels
        raw = f.read(4 * count)
    if len(raw) != 4 * count:
        raise CorruptFileError(
            f"truncated PFM: expected {4 * count} data bytes for {width}x{height}x{channels}, "
            f"got {len(raw)}: {path}"
        )
    data = np.frombuffer(raw, dtype=dtype).astype(np.float32)
    shape = (height, width, 3) if channels == 3 else (height, width)
    return np.ascontiguousarray(np.flipud(data.reshape(shape)))


def write_pfm(path: PathLike, array: np.ndarray, little_endian: bool = True) -> None:
    """Write float ``(H, W)`` or ``(H, W, 3)`` as PFM (rows bottom-to-top, chosen byte order)."""
    array = np.asarray(array, dtype=np.float32)
    if array.ndim == 3 and array.shape[2] == 3:
        header = b"PF"
    elif array.ndim == 2:
        header = b"Pf"
    else:
        raise ValueError(f"PFM holds (H, W) or (H, W, 3), got {array.shape}")
    h, w = array.shape[:2]
    scale = -1.0 if little_endian else 1.0
    data = np.flipud(array).astype("<f4" if little_endian else ">f4")
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    with open(path, "wb") as f:
        f.write(header + b"\n" + f"{w} {h}\n".encode() + f"{scale}\n".encode())
        f.write(data.tobytes())


# ---------------------------------------------------------------------------------------------
# Sintel stereo
# ---------------------------------------------------------------------------------------------


def read_sintel_disparity(path: PathLike) -> np.ndarray:
    """Sintel stereo disparity PNG -> float32 ``(H, W)``, ``d = R·4 + G/2⁶ + B/2¹⁴``."""
    img = _imread(path)
    if img.dtype != np.uint8 or img.ndim != 3 or img.shape[2] < 3:
        raise CorruptFileError(f"Sintel disparity must be 8-bit RGB, got {img.dtype} {img.shape}: {path}")
    b, g, r = (img[:, :, c].astype(np.float64) for c in range(3))  # OpenCV order is BGR
    return (r * 4.0 + g / 2.0**6 + b / 2.0**14).astype(np.float32)


def write_sintel_disparity(path: PathLike, disparity: np.ndarray) -> None:
    """Encode float ``(H, W)`` disparity in [0, 1024) as a Sintel PNG (exact to 2⁻¹⁴ px)."""
    d = np.asarray(disparity, dtype=np.float64)
    if d.ndim != 2 or not np.all(np.isfinite(d)) or d.min() < 0 or d.max() >= 1024:
        raise ValueError("Sintel disparity must be finite (H, W) in [0, 1024)")
    q = np.rint(d * 2.0**14).astype(np.int64)  # fixed point: R = bits 16.., G = 8..15, B = 0..7
    r, g, b = q >> 16, (q >> 8) & 255, q & 255
    _imwrite(path, np.stack([b, g, r], axis=2).astype(np.uint8))


def read_occlusion(path: PathLike) -> np.ndarray:
    """Sintel occlusion (or any 8-bit mask) PNG -> bool ``(H, W)``, True where non-zero."""
    img = _imread(path)
    if img.ndim == 3:
        img = img[:, :, 0]
    return img > 0


def write_occlusion(path: PathLike, mask: np.ndarray) -> None:
    """Write bool ``(H, W)`` as a 0/255 grey PNG."""
    _imwrite(path, np.asarray(mask, dtype=bool).astype(np.uint8) * 255)


# ---------------------------------------------------------------------------------------------
# Dynamic Replica depth and annotations
# ---------------------------------------------------------------------------------------------


def read_dr_depth(path: PathLike) -> np.ndarray:
    """Dynamic Replica depth PNG -> float32 ``(H, W)``: uint16 bits reinterpreted as float16."""
    img = _imread(path)
    if img.dtype != np.uint16 or img.ndim != 2:
        raise CorruptFileError(
            f"Dynamic Replica depth must be a 16-bit single-channel PNG, got {img.dtype} {img.shape}: {path}"
        )
    return np.ascontiguousarray(img).view(np.float16).astype(np.float32)


def write_dr_depth(path: PathLike, depth: np.ndarray) -> None:
    """Write float ``(H, W)`` depth as a 16-bit PNG of its float16 bits."""
    d = np.asarray(depth, dtype=np.float32)
    if d.ndim != 2:
        raise ValueError(f"depth must be (H, W), got {d.shape}")
    _imwrite(path, np.ascontiguousarray(d.astype(np.float16)).view(np.uint16))


def iter_dr_annotations(path: PathLike) -> Iterator[Dict[str, Any]]:
    """The ``frame_annotations_<split>.jgz`` index's per-frame dicts, one at a time.

    The gzip'd JSON list is decoded object by object, so the text, not every dict at once
    (≈1.6 GB for DR train, docs/benchmarks.md), is what a reader that keeps only a few fields of
    each holds at its peak.
    """
    path = _require(path)
    try:
        with gzip.open(path, "rb") as f:
            text = f.read().decode("utf-8")
    except (OSError, EOFError, UnicodeDecodeError) as exc:
        raise CorruptFileError(f"cannot read Dynamic Replica index (gzip JSON): {path}: {exc}") from None
    decoder, pos, end = json.JSONDecoder(), _skip_space(text, 0), len(text)
    if not text.startswith("[", pos):
        raise DatasetFormatError(f"Dynamic Replica index must hold a JSON list: {path}")
    pos = _skip_space(text, pos + 1)
    while pos < end and text[pos] != "]":
        try:
            obj, pos = decoder.raw_decode(text, pos)
        except json.JSONDecodeError as exc:
            raise CorruptFileError(f"cannot read Dynamic Replica index (gzip JSON): {path}: {exc}") from None
        yield obj
        pos = _skip_space(text, pos)
        if pos < end and text[pos] == ",":
            pos = _skip_space(text, pos + 1)
    if pos >= end:
        raise CorruptFileError(f"cannot read Dynamic Replica index (gzip JSON): {path}: the list is not closed")


def _skip_space(text: str, pos: int) -> int:
    while pos < len(text) and text[pos] in " \t\r\n":
        pos += 1
    return pos


def load_dr_annotations(path: PathLike) -> List[Dict[str, Any]]:
    """The ``frame_annotations_<split>.jgz`` index as a list of per-frame dicts."""
    return list(iter_dr_annotations(path))


_NDC_FORMATS = ("ndc_isotropic", "ndc_norm_image_bounds")


def dr_intrinsics(viewpoint: Dict[str, Any], image_size: Sequence[int]) -> np.ndarray:
    """Pixel intrinsics ``K`` (3×3 float64) of an annotation viewpoint; ``image_size = [H, W]``.

    NDC +x points left and +y up, so ``cx = W/2 − p_x·r_x``, ``cy = H/2 − p_y·r_y``; ``r = (s, s)``
    with ``s = min(H, W)/2`` for ``ndc_isotropic``, ``r = (W/2, H/2)`` for ``ndc_norm_image_bounds``.
    No half-pixel shift (dynamic_replica.md §3).
    """
    fmt = viewpoint.get("intrinsics_format", "ndc_norm_image_bounds")
    if fmt not in _NDC_FORMATS:
        raise DatasetFormatError(f"unknown intrinsics_format {fmt!r}; expected one of {_NDC_FORMATS}")
    height, width = float(image_size[0]), float(image_size[1])
    if fmt == "ndc_isotropic":
        rx = ry = min(height, width) / 2.0
    else:
        rx, ry = width / 2.0, height / 2.0
    fx, fy = (float(v) for v in viewpoint["focal_length"])
    px, py = (float(v) for v in viewpoint["principal_point"])
    return np.array(
        [[fx * rx, 0.0, width / 2.0 - px * rx], [0.0, fy * ry, height / 2.0 - py * ry], [0.0, 0.0, 1.0]]
    )


def dr_extrinsics(viewpoint: Dict[str, Any]) -> Tuple[np.ndarray, np.ndarray]:
    """OpenCV world-to-camera ``(R_cv, t_cv)`` of a PyTorch3D row-vector viewpoint.

    ``R_cv = F·Rᵀ``, ``t_cv = F·T`` with ``F = diag(−1, −1, 1)`` (PyTorch3D: +X left, +Y up).
    """
    flip = np.diag([-1.0, -1.0, 1.0])
    rot = np.asarray(viewpoint["R"], dtype=np.float64).reshape(3, 3)
    trans = np.asarray(viewpoint["T"], dtype=np.float64).reshape(3)
    return flip @ rot.T, flip @ trans


def dr_disparity_scale(left: Dict[str, Any], right: Dict[str, Any]) -> float:
    """``S = fx_L · B`` (pixel·depth units) from the left/right annotations of one frame.

    ``B = t_cv,L.x − t_cv,R.x = T_R.x − T_L.x`` must be positive (right camera to the right);
    disparity is then ``S / depth``. The left ``image.size`` ([H, W]) sizes the intrinsics.
    """
    k_left = dr_intrinsics(left["viewpoint"], left["image"]["size"])
    _, t_left = dr_extrinsics(left["viewpoint"])
    r_left = np.asarray(left["viewpoint"]["R"], dtype=np.float64)
    r_right = np.asarray(right["viewpoint"]["R"], dtype=np.float64)
    _, t_right = dr_extrinsics(right["viewpoint"])
    baseline = float(t_left[0] - t_right[0])
    name = left.get("sequence_name", "?")
    if not baseline > 0:
        raise DatasetFormatError(
            f"sequence {name!r}: stereo baseline T_R.x - T_L.x = {baseline} must be > 0 "
            "(right camera to the right of the left one)"
        )
    if not np.allclose(r_left, r_right, atol=1e-4):
        warnings.warn(f"sequence {name!r}: left and right rotations differ; the rig is not rectified")
    if max(abs(t_left[1] - t_right[1]), abs(t_left[2] - t_right[2])) > 0.01 * baseline:
        warnings.warn(f"sequence {name!r}: stereo baseline has y/z components; treating it as pure x")
    return float(k_left[0, 0] * baseline)


def dr_depth_to_disparity(depth: np.ndarray, scale: float) -> Tuple[np.ndarray, np.ndarray]:
    """Depth ``(H, W)`` -> (disparity, valid): ``d = S / max(Z, 1e-5)``.

    Invalid (d set to 0): ``Z < 1e-5``, non-finite d (NaN depth), ``d == 0`` (+inf depth), ``d ≥ 512``.
    """
    depth = np.asarray(depth, dtype=np.float32)
    with np.errstate(divide="ignore", invalid="ignore"):
        disp = np.float32(scale) / np.maximum(depth, np.float32(1e-5))
        valid = (depth >= 1e-5) & np.isfinite(disp) & (disp != 0) & (np.abs(disp) < 512)
    return np.where(valid, disp, np.float32(0)).astype(np.float32), valid
