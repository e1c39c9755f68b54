"""Peak memory and speed of ``scripts/demo.py`` against the video's length.

Writes a side-by-side mp4 of a textured panning scene for each length (frames are generated and
written one at a time), runs the demo on it in a fresh process and reports that process's peak
resident set size (``wait4`` rusage ``ru_maxrss``) and its frames per second::

    python tools/measure_demo_memory.py --frames 50 500 --modes streaming windowed

Without ``--checkpoint`` the tiny preset with random weights is used (memory and speed do not
depend on the weights). Everything goes to a temporary folder that is removed afterwards.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np

ROOT = Path(__file__).resolve().parents[1]


def write_sbs_video(path: Path, frames: int, height: int, width: int, disparity: int = 8) -> None:
    """A panning textured scene, the right view shifted by ``disparity`` px, as one sbs mp4."""
    rng = np.random.default_rng(0)
    span = width + frames + disparity
    base = cv2.resize(rng.integers(0, 256, (height // 4, span // 4 + 1, 3), dtype=np.uint8),
                      (span, height), interpolation=cv2.INTER_CUBIC)
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"mp4v"), 25, (2 * width, height))
    for t in range(frames):
        left = base[:, disparity + t : disparity + t + width]
        right = base[:, t : t + width]
        writer.write(np.ascontiguousarray(np.concatenate([left, right], axis=1)))
    writer.release()


def random_checkpoint(path: Path) -> Path:
    import torch
    from omegaconf import OmegaConf

    from ppmstereo.config import load_config
    from ppmstereo.networks import build_model
    from ppmstereo.checkpoint import save_checkpoint

    cfg = load_config(str(ROOT / "configs" / "model" / "ppmstereo_tiny.yaml"))
    torch.manual_seed(0)
    return save_checkpoint(path, {"config": OmegaConf.to_container(cfg, resolve=True),
                                  "model": build_model(cfg.model).state_dict()})


def measure(argv: list[str]) -> tuple[float, float]:
    """Run the demo with ``argv`` in a new process: (peak RSS in MiB, wall seconds)."""
    start = time.perf_counter()
    proc = subprocess.Popen([sys.executable, str(ROOT / "scripts" / "demo.py"), *argv],
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    _, status, usage = os.wait4(proc.pid, 0)
    proc.returncode = os.waitstatus_to_exitcode(status)
    err = proc.stderr.read().decode() if proc.stderr else ""
    if proc.returncode != 0:
        raise SystemExit(f"demo failed ({proc.returncode}): {err.strip().splitlines()[-1:]}")
    return usage.ru_maxrss / 1024.0, time.perf_counter() - start  # Linux: ru_maxrss in KiB


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--frames", type=int, nargs="+", default=[50, 500])
    p.add_argument("--modes", nargs="+", default=["streaming", "windowed"])
    p.add_argument("--height", type=int, default=128)
    p.add_argument("--width", type=int, default=256)
    p.add_argument("--checkpoint", default=None)
    p.add_argument("--iters", type=int, default=None)
    p.add_argument("extra", nargs="*", help="more demo arguments, after --")
    args = p.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        tmp_path = Path(tmp)
        ckpt = Path(args.checkpoint) if args.checkpoint else random_checkpoint(tmp_path / "tiny.pt")
        rows = []
        for n in args.frames:
            video = tmp_path / f"sbs_{n}.mp4"
            write_sbs_video(video, n, args.height, args.width)
            for mode in args.modes:
                out = tmp_path / f"out_{mode}_{n}"
                argv = ["--sbs", str(video), "--checkpoint", str(ckpt), "--mode", mode, "--out", str(out),
                        "--no-progress", *(["--iters", str(args.iters)] if args.iters else []), *args.extra]
                peak, wall = measure(argv)
                meta = json.loads((out / "meta.json").read_text())
                row = {"frames": n, "mode": mode, "size": f"{args.width}x{args.height}", "peak_rss_mib": round(peak, 1),
                       "wall_s": round(wall, 1), "inference_fps": round(meta["frames_per_second"], 2),
                       "files": len(list((out / "disparity").iterdir()))}
                rows.append(row)
                print(json.dumps(row), flush=True)
    print("| frames | mode | size | peak RSS (MiB) | frames/s (inference + exports) | wall (s) |")
    print("|---|---|---|---|---|---|")
    for r in rows:
        print(f"| {r['frames']} | {r['mode']} | {r['size']} | {r['peak_rss_mib']} | {r['inference_fps']} | {r['wall_s']} |")


if __name__ == "__main__":
    main()
