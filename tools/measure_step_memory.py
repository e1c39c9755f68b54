"""Peak memory of one CPU training step per memory policy (the read-out's kernel shows here).

    python tools/measure_step_memory.py --policies none latest xmem rmem ppm --frames 8 --k 5 \
        --height 128 --width 256

Each policy runs in a fresh process: the model (``--config``, default the tiny preset) is built,
one clip of random frames made, and one training step (forward at ``--iters``, backward) taken.
Reported: the peak RSS of the process (``ru_maxrss``), the RSS before the step, and their
difference, i.e. what the step itself added at its peak (activations kept for backward, the
attention's work buffers, gradients). CPU only; a GPU's memory is sized by
``tools/profile_model.py``. Run it on an otherwise idle machine: RSS is the process's own, but
the allocator's reuse depends on the order of allocations, so compare policies within one run.
"""

from __future__ import annotations

import argparse
import json
import resource
import subprocess
import sys
from pathlib import Path
from typing import Optional

ROOT = Path(__file__).resolve().parents[1]


def worker(args: argparse.Namespace) -> dict:
    import torch

    from ppmstereo.config import load_config
    from ppmstereo.machine import rss_mib
    from ppmstereo.networks import build_model

    torch.manual_seed(0)
    cfg = load_config(args.config, [f"model.memory.policy={args.worker}", f"model.memory.k={args.k}"])
    model = build_model(cfg.model).train()
    left = torch.rand(1, args.frames, 3, args.height, args.width) * 255
    right = left.roll(-3, dims=-1)
    before = rss_mib()
    out = model(left, right, iters=args.iters)
    sum(p.mean() for p in out.predictions).backward()
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    return {"policy": args.worker, "rss_before_mib": before, "peak_mib": peak, "step_peak_mib": peak - before}


def parse_args(argv: Optional[list[str]] = None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--config", default=str(ROOT / "configs" / "model" / "ppmstereo_tiny.yaml"))
    p.add_argument("--policies", nargs="+", default=["none", "full", "latest", "xmem", "rmem", "ppm"])
    p.add_argument("--frames", type=int, default=8)
    p.add_argument("--k", type=int, default=5)
    p.add_argument("--height", type=int, default=128)
    p.add_argument("--width", type=int, default=256)
    p.add_argument("--iters", type=int, default=4)
    p.add_argument("--worker", help=argparse.SUPPRESS)
    return p.parse_args(argv)


def main(argv: Optional[list[str]] = None) -> list[dict]:
    args = parse_args(argv)
    if args.worker:
        print(json.dumps(worker(args)))
        return []
    rows = []
    base = [sys.executable, str(Path(__file__).resolve()), "--config", args.config, "--frames", str(args.frames),
            "--k", str(args.k), "--height", str(args.height), "--width", str(args.width), "--iters", str(args.iters)]
    print(f"one training step, T={args.frames} {args.height}x{args.width} K={args.k} N={args.iters}, {args.config}")
    for policy in args.policies:
        done = subprocess.run([*base, "--worker", policy], capture_output=True, text=True, check=True)
        row = json.loads(done.stdout.strip().splitlines()[-1])
        rows.append(row)
        print(f"{policy:<8s} peak RSS {row['peak_mib']:8.1f} MiB, before the step {row['rss_before_mib']:7.1f} MiB, "
              f"the step's peak {row['step_peak_mib']:8.1f} MiB", flush=True)
    return rows


if __name__ == "__main__":
    main()
