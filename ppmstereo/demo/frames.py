"""Stereo frames from disk, read lazily: image folders, video files, side-by-side videos.

A :class:`FrameReader` is one view (or one side-by-side stream): it knows its frame count and
size without decoding every frame and yields RGB ``uint8 (H, W, 3)`` frames for increasing
source indices, one at a time. :class:`StereoSource` pairs a left and a right reader, checks
that they agree (size, frame count), applies ``--start/--stride/--max-frames`` and yields
:class:`StereoFrame` objects in order. Nothing here holds more than one frame per view.
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from pathlib import Path
from typing import Iterable, Iterator, Optional, Sequence, Union

import cv2
import numpy as np

from ppmstereo.demo.errors import DemoError

PathLike = Union[str, Path]

IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff", ".ppm", ".pgm", ".webp")


def _natural_key(path: Path) -> list:
    """Sort key that orders ``frame_2.png`` before ``frame_10.png``."""
    return [int(part) if part.isdigit() else part.lower() for part in re.split(r"(\d+)", path.name)]


def read_rgb(path: PathLike) -> np.ndarray:
    """An image file as RGB ``uint8 (H, W, 3)``; grey is replicated, alpha dropped, 16 bit scaled.

    Raises:
        DemoError: naming ``path`` if it is missing or cannot be decoded.
    """
    path = Path(path)
    if not path.is_file():
        raise DemoError(f"image not found: {path}")
    img = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if img is None:
        raise DemoError(f"cannot read image (corrupt or not an image): {path}")
    if img.dtype == np.uint16:
        img = (img.astype(np.float32) / 257.0 + 0.5).astype(np.uint8)
    elif img.dtype != np.uint8:
        raise DemoError(f"expected an 8- or 16-bit image, got {img.dtype}: {path}")
    if img.ndim == 2:
        img = img[:, :, None]
    if img.shape[2] == 1:
        return np.repeat(img, 3, axis=2)
    return np.ascontiguousarray(img[:, :, 2::-1])  # BGR(A) -> RGB


class FrameReader:
    """One stream of frames. Subclasses set ``name``, ``num_frames``, ``size`` and ``fps``.

    Attributes:
        name: the path (or a label) for messages.
        num_frames: number of frames in the stream.
        size: ``(H, W)`` of every frame.
        fps: frame rate if known (video files), else None.
    """

    name: str
    num_frames: int
    size: tuple[int, int]
    fps: Optional[float] = None

    def frames(self, indices: Sequence[int]) -> Iterator[np.ndarray]:  # pragma: no cover - interface
        """Yield RGB ``uint8 (H, W, 3)`` frames at increasing source ``indices``, lazily."""
        raise NotImplementedError


class ImageFolderReader(FrameReader):
    """A folder of images in natural name order (or one image file: a one-frame stream)."""

    def __init__(self, path: PathLike) -> None:
        path = Path(path)
        if path.is_dir():
            files = sorted((p for p in path.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES), key=_natural_key)
            if not files:
                raise DemoError(f"no images ({', '.join(IMAGE_SUFFIXES)}) in folder {path}")
        elif path.is_file():
            files = [path]
        else:
            raise DemoError(f"input not found: {path}")
        self.name, self.files = str(path), files
        self.num_frames = len(files)
        first = read_rgb(files[0])
        self.size = (int(first.shape[0]), int(first.shape[1]))

    def frames(self, indices: Sequence[int]) -> Iterator[np.ndarray]:
        for i in indices:
            img = read_rgb(self.files[i])
            if img.shape[:2] != self.size:
                raise DemoError(
                    f"{self.files[i]} is {img.shape[1]}x{img.shape[0]}, but the first image of "
                    f"{self.name} is {self.size[1]}x{self.size[0]} (all frames must have one size)"
                )
            yield img


class VideoFileReader(FrameReader):
    """A video file through OpenCV; frames are decoded in order, skipped ones only grabbed.

    The frame count is the container's (counted by demuxing when it reports none); a stream that
    ends before it is an error naming the file and the frame, never a silently shorter result.
    """

    def __init__(self, path: PathLike) -> None:
        path = Path(path)
        if not path.is_file():
            raise DemoError(f"input not found: {path}")
        cap = cv2.VideoCapture(str(path))
        try:
            if not cap.isOpened():
                raise DemoError(f"cannot open video (corrupt or unsupported format): {path}")
            count = int(round(cap.get(cv2.CAP_PROP_FRAME_COUNT)))
            width = int(cap.get(cv2.CAP_PROP_FRAME_WIDTH))
            height = int(cap.get(cv2.CAP_PROP_FRAME_HEIGHT))
            fps = float(cap.get(cv2.CAP_PROP_FPS))
            if count < 1:  # some containers do not say: count by demuxing once
                count = 0
                while cap.grab():
                    count += 1
        finally:
            cap.release()
        if count < 1 or width < 1 or height < 1:
            raise DemoError(f"cannot read video {path}: it reports {count} frames of {width}x{height}")
        self.name, self.path = str(path), path
        self.num_frames, self.size = count, (height, width)
        self.fps = fps if fps > 0 else None

    def frames(self, indices: Sequence[int]) -> Iterator[np.ndarray]:
        cap = cv2.VideoCapture(str(self.path))
        try:
            pos = 0
            for i in indices:
                while pos < i:  # frames between the selected ones: demux only
                    if not cap.grab():
                        raise DemoError(f"video {self.path} ended after {pos} frames, expected {self.num_frames}")
                    pos += 1
                ok, bgr = cap.read()
                if not ok or bgr is None:
                    raise DemoError(f"cannot decode frame {i} of video {self.path} (it reports {self.num_frames} frames)")
                pos += 1
                if bgr.shape[:2] != self.size:
                    raise DemoError(f"frame {i} of {self.path} is {bgr.shape[1]}x{bgr.shape[0]}, expected {self.size[1]}x{self.size[0]}")
                yield np.ascontiguousarray(bgr[:, :, ::-1])
        finally:
            cap.release()


class ArrayReader(FrameReader):
    """Frames held in memory, ``(T, H, W, 3)`` uint8 RGB (the built-in synthetic clip)."""

    def __init__(self, frames: np.ndarray, name: str = "<array>") -> None:
        if frames.ndim != 4 or frames.shape[-1] != 3 or frames.dtype != np.uint8:
            raise ValueError(f"frames must be uint8 (T, H, W, 3), got {frames.dtype} {frames.shape}")
        self.name, self.data = name, frames
        self.num_frames, self.size = int(frames.shape[0]), (int(frames.shape[1]), int(frames.shape[2]))

    def frames(self, indices: Sequence[int]) -> Iterator[np.ndarray]:
        for i in indices:
            yield self.data[i]


def open_reader(path: PathLike) -> FrameReader:
    """A folder or image file -> :class:`ImageFolderReader`; any other file -> :class:`VideoFileReader`."""
    path = Path(path)
    if path.is_dir() or path.suffix.lower() in IMAGE_SUFFIXES:
        return ImageFolderReader(path)
    return VideoFileReader(path)


@dataclass
class StereoFrame:
    """One selected stereo pair.

    Attributes:
        index: position in the selected sequence, 0, 1, 2, ...
        number: output number = source index - ``start`` (000000 is the first frame read).
        source_index: index of the frame in the input stream.
        left, right: RGB ``uint8 (H, W, 3)``.
    """

    index: int
    number: int
    source_index: int
    left: np.ndarray
    right: np.ndarray


class StereoSource:
    """A checked, selected stereo sequence that yields its frames lazily, as often as asked.

    Args:
        left, right: the two views' readers; or ``left`` alone with ``side_by_side=True``, whose
            frames hold the left view in the left half and the right view in the right half.
        start, stride, max_frames: selection ``start, start + stride, ...``, at most
            ``max_frames`` frames (``None``: to the end).
        name: a label for outputs.

    Raises:
        DemoError: views of different sizes or frame counts, an odd side-by-side width, an empty
            selection or bad selection values; the message names both inputs.
    """

    def __init__(
        self,
        left: FrameReader,
        right: Optional[FrameReader] = None,
        *,
        side_by_side: bool = False,
        start: int = 0,
        stride: int = 1,
        max_frames: Optional[int] = None,
        name: str = "video",
    ) -> None:
        if side_by_side == (right is not None):
            raise ValueError("give a right reader, or side_by_side=True, not both or neither")
        if start < 0 or stride < 1 or (max_frames is not None and max_frames < 1):
            raise DemoError(f"need --start >= 0, --stride >= 1, --max-frames >= 1; got {start}, {stride}, {max_frames}")
        self.left_reader, self.right_reader, self.side_by_side = left, right, side_by_side
        self.name = name
        h, w = left.size
        if side_by_side:
            if w % 2:
                raise DemoError(f"side-by-side input {left.name} is {w} px wide; expected an even width (two equal halves)")
            w //= 2
        else:
            assert right is not None
            if right.size != left.size:
                raise DemoError(
                    f"left and right differ in size: {left.name} is {left.size[1]}x{left.size[0]}, "
                    f"{right.name} is {right.size[1]}x{right.size[0]}"
                )
            if right.num_frames != left.num_frames:
                raise DemoError(
                    f"left and right differ in frame count: {left.name} has {left.num_frames}, "
                    f"{right.name} has {right.num_frames}"
                )
        self.size = (h, w)
        self.fps = left.fps
        self.start, self.stride = start, stride
        if start >= left.num_frames:
            raise DemoError(f"--start {start} is past the end of {left.name} ({left.num_frames} frames)")
        indices = range(start, left.num_frames, stride)
        if max_frames is not None:
            indices = indices[:max_frames]
        self.source_indices = list(indices)

    @property
    def num_frames(self) -> int:
        """Number of selected frames."""
        return len(self.source_indices)

    def __iter__(self) -> Iterator[StereoFrame]:
        idx = self.source_indices
        if self.side_by_side:
            w = self.size[1]
            pairs: Iterable = ((f[:, :w], f[:, w:]) for f in self.left_reader.frames(idx))
        else:
            assert self.right_reader is not None
            pairs = zip(self.left_reader.frames(idx), self.right_reader.frames(idx))
        for i, (src, (left, right)) in enumerate(zip(idx, pairs)):
            yield StereoFrame(i, src - self.start, src, np.ascontiguousarray(left), np.ascontiguousarray(right))

    def left_frames(self) -> Iterator[np.ndarray]:
        """The selected left views only (for the second, colour-mapping pass)."""
        if self.side_by_side:
            w = self.size[1]
            return (np.ascontiguousarray(f[:, :w]) for f in self.left_reader.frames(self.source_indices))
        return self.left_reader.frames(self.source_indices)


def south_kensington_readers(path: PathLike) -> tuple[ImageFolderReader, ImageFolderReader]:
    """The two views of one South Kensington sequence ``<path>/images/{left,right}/*.png``.

    Raises:
        DemoError: naming the folder when it does not have that layout or the names differ.
    """
    path = Path(path)
    left_dir, right_dir = path / "images" / "left", path / "images" / "right"
    if not left_dir.is_dir() or not right_dir.is_dir():
        found = sorted(p.parent.parent.relative_to(path).as_posix() for p in path.glob("*/*/images/left")) + sorted(
            p.parent.parent.relative_to(path).as_posix() for p in path.glob("*/images/left"))
        hint = f"; sequences below it: {', '.join(found[:5])}" if found else ""
        raise DemoError(f"{path} is not a South Kensington sequence (expected {path}/images/left and images/right){hint}")
    left, right = ImageFolderReader(left_dir), ImageFolderReader(right_dir)
    if [p.name for p in left.files] != [p.name for p in right.files]:
        raise DemoError(f"{left_dir} and {right_dir} hold different frames ({left.num_frames} vs {right.num_frames}; names must match)")
    return left, right


__all__ = [
    "IMAGE_SUFFIXES",
    "ArrayReader",
    "FrameReader",
    "ImageFolderReader",
    "StereoFrame",
    "StereoSource",
    "VideoFileReader",
    "open_reader",
    "read_rgb",
    "south_kensington_readers",
]
