"""``python scripts/demo.py``: disparity, depth and point clouds from a rectified stereo video.

Inputs (one of): ``--left L --right R`` (each a folder of images, one image or a video file),
``--sbs VIDEO`` (left view in the left half), ``--south-kensington DIR`` (one sequence
``DIR/images/{left,right}/``), or nothing: a short built-in synthetic clip. ``--checkpoint``
is required for the user's own frames and videos; for the built-in clip it defaults to the newest
``runs/*/checkpoints/last.pt``. See the README section
"Run on your own video" for the exports and conventions.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Optional, Sequence

import numpy as np
import torch
from tqdm import tqdm

from ppmstereo.demo.calibration import read_calibration
from ppmstereo.demo.disparity_files import DISP_FORMATS, read_disparity
from ppmstereo.demo.errors import DemoError
from ppmstereo.demo.exporter import Exporter, clear_previous_outputs
from ppmstereo.demo.frames import ArrayReader, StereoSource, open_reader, south_kensington_readers
from ppmstereo.demo.rectification import rectification_warnings
from ppmstereo.demo.runner import MODES, predict_video, processing_size
from ppmstereo.demo.visualize import write_video
from ppmstereo.demo.weights import SYNTHETIC_NOTE, load_model, newest_checkpoint
from ppmstereo.spec.plugins import import_plugins, resolve_import
from ppmstereo.errors import UserError
from ppmstereo.runtime import AMP_MODES, computes_on_cpu, resolve_device
from ppmstereo.runtime import flush_denormals

SYNTHETIC_FRAMES = 30


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="scripts/demo.py",
        description="Disparity (and depth, point clouds) of a rectified stereo video with PPMStereo.",
    )
    src = p.add_argument_group("input (one of; none: a short built-in synthetic clip)")
    src.add_argument("--left", help="left view: folder of images, an image, or a video file")
    src.add_argument("--right", help="right view, same kind and size as --left")
    src.add_argument("--sbs", help="side-by-side video (or folder): left view in the left half")
    src.add_argument("--south-kensington", metavar="DIR", help="one sequence DIR/images/{left,right}/*.png")
    sel = p.add_argument_group("frames")
    sel.add_argument("--start", type=int, default=0, help="first source frame (default 0)")
    sel.add_argument("--stride", type=int, default=1, help="use every k-th frame (default 1)")
    sel.add_argument("--max-frames", type=int, default=None, help="at most this many frames")
    sel.add_argument("--max-res", type=int, default=None,
                     help="shrink so the longest side is at most this (disparity is rescaled to the input resolution)")
    run = p.add_argument_group("model")
    run.add_argument("--checkpoint", help="a ppmstereo checkpoint; required for your own frames or video "
                                          "(the built-in synthetic clip: newest runs/*/checkpoints/last.pt)")
    run.add_argument("--imports", nargs="+", default=[], metavar="PLUGIN",
                     help="plug-in modules or .py files the checkpoint's config names (its imports:), "
                          "relative to the working directory")
    run.add_argument("--runs-dir", default="runs", help="where to look for the newest checkpoint (default runs)")
    run.add_argument("--mode", choices=MODES, default="windowed",
                     help="windowed: the paper's protocol (overlapping windows); streaming: consecutive windows carrying the memory")
    run.add_argument("--window", type=int, default=20, help="frames per window (default 20)")
    run.add_argument("--window-stride", type=int, default=None,
                     help="frames between windows (default: window/2 windowed, window streaming)")
    run.add_argument("--iters", type=int, default=None, help="refinement iterations N (default: the checkpoint's test_iters)")
    run.add_argument("--amp", choices=AMP_MODES, default="none", help="autocast dtype (fp16 needs CUDA)")
    run.add_argument("--device", default="auto", help="auto | cpu | cuda | cuda:N (default auto)")
    out = p.add_argument_group("outputs")
    out.add_argument("--out", help="output folder (default runs/demo/<input name>)")
    out.add_argument("--disp-format", choices=DISP_FORMATS, default="npy", help="disparity files (default npy)")
    out.add_argument("--no-video", action="store_true", help="skip disparity.mp4")
    out.add_argument("--fps", type=float, default=None, help="frame rate of disparity.mp4 (default: the input's, else 10)")
    out.add_argument("--calib", help="calibration: JSON {fx, fy, cx, cy, baseline [m], doffs} or Middlebury calib.txt")
    out.add_argument("--save-ply", action="store_true", help="coloured point clouds cloud/NNNNNN.ply (needs --calib)")
    out.add_argument("--max-depth", type=float, default=None, help="drop points farther than this many metres")
    out.add_argument("--min-confidence", type=float, default=None,
                     help="drop points below this confidence (when the model gives one)")
    out.add_argument("--synthetic-frames", type=int, default=SYNTHETIC_FRAMES,
                     help=f"frames of the built-in clip (default {SYNTHETIC_FRAMES})")
    out.add_argument("--no-progress", action="store_true", help="no progress bar")
    return p


def _device(name: str) -> torch.device:
    try:
        return resolve_device(name, option="--device")
    except UserError as exc:
        raise DemoError(str(exc)) from None


def _synthetic_source(cfg: Any, frames: int) -> tuple[StereoSource, np.ndarray]:
    """A short clip of the synthetic test split at the training size, with its exact GT."""
    from ppmstereo.data.synthetic import SyntheticStereoVideo

    syn = cfg.data.synthetic if "data" in cfg else None
    h, w = (int(syn.height), int(syn.width)) if syn is not None else (64, 128)
    clip = SyntheticStereoVideo("test", 1, frames, h, w).render(0)
    to8 = lambda x: np.clip(np.rint(x), 0, 255).astype(np.uint8)  # noqa: E731
    source = StereoSource(ArrayReader(to8(clip["left"]), "synthetic/left"),
                          ArrayReader(to8(clip["right"]), "synthetic/right"), name="synthetic")
    return source, clip["disparity"]


def _source(args: argparse.Namespace) -> Optional[StereoSource]:
    """The input of the arguments, or None for the built-in clip."""
    given = [name for name, v in (("--left/--right", args.left or args.right), ("--sbs", args.sbs),
                                  ("--south-kensington", args.south_kensington)) if v]
    if len(given) > 1:
        raise DemoError(f"give one input, got {' and '.join(given)}")
    sel = dict(start=args.start, stride=args.stride, max_frames=args.max_frames)
    if args.left or args.right:
        if not (args.left and args.right):
            raise DemoError("--left and --right go together (or use --sbs for a side-by-side video)")
        return StereoSource(open_reader(args.left), open_reader(args.right), name=Path(args.left).stem, **sel)
    if args.sbs:
        return StereoSource(open_reader(args.sbs), side_by_side=True, name=Path(args.sbs).stem, **sel)
    if args.south_kensington:
        left, right = south_kensington_readers(args.south_kensington)
        return StereoSource(left, right, name=Path(args.south_kensington).name, **sel)
    return None


def _say(message: str) -> None:
    print(message, file=sys.stderr)


def run(argv: Optional[Sequence[str]] = None) -> dict[str, Any]:
    """Run the demo; returns the ``meta.json`` content. Raises :class:`DemoError` on bad input.

    CPU denormals are flushed to zero while it runs (ppmstereo/runtime.py).
    """
    args = build_parser().parse_args(argv)
    with flush_denormals(computes_on_cpu(args.device)):
        return _run(args)


@dataclass
class _Job:
    """Everything the demo decided before predicting: input, model, sizes, calibration, output."""

    source: StereoSource
    gt: Optional[np.ndarray]  # the built-in clip's exact disparity (T, H, W), else None
    device: torch.device
    ckpt: Path
    model: torch.nn.Module
    origin: Any
    iters: int
    proc: tuple[int, int]
    calib: Any
    out: Path


def _run(args: argparse.Namespace) -> dict[str, Any]:
    job = _prepare(args)
    exporter, errors, seconds = _predict(job, args)
    return _write_outputs(job, args, exporter, errors, seconds)


def _prepare(args: argparse.Namespace) -> _Job:
    """Check the arguments and the input (before the slower model load), load the model, and
    choose the iterations, processing size, calibration and output directory."""
    if args.save_ply and not args.calib:
        raise DemoError("--save-ply needs --calib FILE (intrinsics and baseline)")
    source = _source(args)  # input errors before the (slower) model load
    device = _device(args.device)
    if args.amp == "fp16" and device.type != "cuda":
        raise DemoError("--amp fp16 needs a CUDA device; use --amp bf16 or none on CPU")
    if source is not None and not args.checkpoint:
        # the newest run is usually the quick start's tiny synthetic model, which says nothing
        # about a real rig's frames: the weights for the user's own input are named, not guessed
        raise DemoError("--checkpoint PATH is required for your own frames or video (the newest run under "
                        f"{args.runs_dir}/ is the default only for the built-in synthetic clip); e.g. a converted "
                        "release, docs/released_networks.md")
    ckpt = Path(args.checkpoint) if args.checkpoint else newest_checkpoint(args.runs_dir)
    import_plugins([resolve_import(name, Path.cwd(), "--imports") for name in args.imports])
    model, cfg, origin = load_model(ckpt, device)
    _say(f"checkpoint: {ckpt} ({origin.describe()})")
    if origin.synthetic_only:
        _say(SYNTHETIC_NOTE.format(path=ckpt))
    gt = None
    if source is None:
        source, gt = _synthetic_source(cfg, args.synthetic_frames)
        _say(f"no input given: running on a {source.num_frames}-frame synthetic clip (see --help for inputs)")
    iters = int(args.iters if args.iters is not None else cfg.model.test_iters)
    if iters < 1:
        raise DemoError(f"--iters must be >= 1, got {iters}")
    height, width = source.size
    calib = None
    if args.calib:
        calib, calib_warnings = read_calibration(args.calib)
        calib.check_size(height, width)
        for line in calib_warnings:
            _say(f"warning: {line}")
    first = next(iter(source))
    for line in rectification_warnings(first.left, first.right):
        _say(f"warning: {line}")
    del first
    out = Path(args.out) if args.out else Path(args.runs_dir) / "demo" / source.name
    out.mkdir(parents=True, exist_ok=True)
    clear_previous_outputs(out)
    return _Job(source, gt, device, ckpt, model, origin, iters, processing_size(height, width, args.max_res),
                calib, out)


def _predict(job: _Job, args: argparse.Namespace) -> tuple[Exporter, list[float], float]:
    """Predict every frame and hand it to the exporter as it comes; returns the exporter, the
    per-frame EPE against the built-in clip's ground truth (empty otherwise) and the seconds."""
    height, width = job.source.size
    proc = job.proc
    _say(f"{job.source.num_frames} frames of {width}x{height}"
         + (f", processed at {proc[1]}x{proc[0]}" if proc != (height, width) else "")
         + f"; {args.mode}, window {args.window}, N={job.iters}, {job.device}, amp {args.amp} -> {job.out}")
    exporter = Exporter(job.out, args.disp_format, job.calib, args.save_ply, args.max_depth, args.min_confidence)
    errors: list[float] = []
    t0 = time.perf_counter()
    bar = tqdm(total=job.source.num_frames, unit="frame", desc=args.mode, disable=args.no_progress, file=sys.stderr)
    try:
        for pred in predict_video(job.model, job.source, mode=args.mode, window=args.window,
                                  stride=args.window_stride, iters=job.iters, amp=args.amp, max_res=args.max_res):
            exporter.add(pred)
            if job.gt is not None:
                errors.append(float(np.abs(pred.disparity - job.gt[pred.frame.source_index]).mean()))
            bar.update(1)
    finally:
        bar.close()
    return exporter, errors, time.perf_counter() - t0


def _write_outputs(job: _Job, args: argparse.Namespace, exporter: Exporter, errors: list[float],
                   seconds: float) -> dict[str, Any]:
    """The side-by-side video and ``meta.json``; returns the meta as written."""
    source, out = job.source, job.out
    if args.min_confidence is not None and not exporter.has_confidence:
        _say("warning: the model gives no confidence at inference; --min-confidence was not applied")
    frames_done = len(exporter.frames)
    lo, hi = exporter.colour_range.range()
    video_frames = None
    if not args.no_video:
        disparities = (read_disparity(p) for p in exporter.disparity_paths)
        video_frames = write_video(out / "disparity.mp4", source.left_frames(), disparities, lo, hi, args.fps or source.fps)
    meta = {
        "input": {"name": source.name, "left": source.left_reader.name,
                  "right": None if source.right_reader is None else source.right_reader.name,
                  "side_by_side": source.side_by_side, "start": source.start, "stride": source.stride,
                  "size": list(source.size), "processed_size": list(job.proc)},
        "checkpoint": str(job.ckpt), "weights": job.origin.describe(),
        "trained_only_on_synthetic": job.origin.synthetic_only,
        "mode": args.mode, "window": args.window, "window_stride": args.window_stride, "iters": job.iters,
        "amp": args.amp, "device": str(job.device), "seconds": seconds,
        "frames_per_second": frames_done / seconds if seconds > 0 else None, "video_frames": video_frames,
        "conventions": "disparity in pixels of the input resolution, of the left view, positive "
                       "(left x matches right x - d); depth in metres; rectified input",
    }
    if errors:
        meta["synthetic_epe_px"] = float(np.mean(errors))
    exporter.write_meta(meta)
    _say(f"{frames_done} frames in {seconds:.1f} s ({frames_done / max(seconds, 1e-9):.2f} frames/s); "
         f"colour range {lo:.1f}..{hi:.1f} px; wrote {out}")
    if errors:
        _say(f"synthetic clip: EPE {np.mean(errors):.3f} px against its exact ground truth")
    return json.loads((out / "meta.json").read_text())


__all__ = ["build_parser", "run"]
