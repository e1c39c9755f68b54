"""The dropout probe's decisive pair on one GPU: does the memory carry information? (docs/memory.md)

    python tools/gpu_probe.py --out runs/gpu_probe            # on a GPU: 2 configs x 3 seeds x 1000 steps

The pair is ``configs/control/blind_ppm_open.yaml`` (every path between frames off except the
memory, its read-out gate open from step 0) against ``configs/control/blind.yaml`` (no path
between frames at all), on the probe's data (``configs/data/synthetic_dropout.yaml``: some frames
carry no stereo signal, so only another frame can answer them). On a CPU each run was 200 steps
and the paired differences stayed inside their noise (docs/results.md); this is the run at
``--steps`` (>= 1000) and ``--seeds`` (>= 3) that would settle it.

Every (config, seed) is its own ``scripts/ablate.py CONFIG --seeds N --seed S`` process, all
started at once on the one device (the tiny model leaves a GPU mostly idle, so they overlap), each
in ``<out>/<config>_seed<S>``; then ``ablate.py --combine ... --reference blind`` writes and
prints the seeded table, the criterion and the paired per-seed differences with their 95 %
intervals (``<out>/combined/ablation.md``). Re-running resumes or skips finished runs. The
target is 8 minutes on one GPU (``--budget-minutes``): the elapsed time is printed against it.

``--device cpu`` with a few ``--steps`` and small ``--set`` sizes rehearses the whole path on a
CPU (tests/test_gpu_probe.py).
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import time
from pathlib import Path
from typing import Optional

ROOT = Path(__file__).resolve().parents[1]
PAIR = (ROOT / "configs" / "control" / "blind_ppm_open.yaml", ROOT / "configs" / "control" / "blind.yaml")
DATA = ROOT / "configs" / "data" / "synthetic_dropout.yaml"
REFERENCE = "blind"


def parse_args(argv: Optional[list[str]] = None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--out", type=Path, default=Path("runs") / "gpu_probe", help="parent of the run dirs")
    p.add_argument("--steps", type=int, default=1000, help="training steps per run (the decisive run: >= 1000)")
    p.add_argument("--seeds", type=int, default=3, help="seeds per config (the decisive run: >= 3)")
    p.add_argument("--device", default="cuda", help="cuda (the run) or cpu (a rehearsal)")
    p.add_argument("--threads", type=int, default=2, help="OMP_NUM_THREADS of each process")
    p.add_argument("--budget-minutes", type=float, default=8.0, help="the target wall time")
    p.add_argument("--set", dest="overrides", nargs="*", default=[], metavar="KEY=VALUE",
                   help="config overrides for every run (e.g. smaller data for a rehearsal)")
    args = p.parse_args(argv)
    if args.seeds < 2:
        p.error("--seeds must be >= 2: the paired differences need two seeds (the decisive run: 3)")
    return args


def run_commands(args: argparse.Namespace) -> list[tuple[str, list[str]]]:
    """(run name, command) of every (config, seed) process."""
    out = args.out.resolve()
    sets = ["train.val_every=-1", f"train.device={args.device}", f"eval.device={args.device}", *args.overrides]
    runs = []
    for config in PAIR:
        for seed in range(args.seeds):
            name = f"{config.stem}_seed{seed}"
            runs.append((name, [sys.executable, str(ROOT / "scripts" / "ablate.py"), str(config),
                                "--steps", str(args.steps), "--seeds", str(args.seeds), "--seed", str(seed),
                                "--data-config", str(DATA), "--reference", REFERENCE,
                                "--out", str(out / name), "--set", *sets]))
    return runs


def main(argv: Optional[list[str]] = None) -> int:
    args = parse_args(argv)
    out = args.out.resolve()
    out.mkdir(parents=True, exist_ok=True)
    env = {**os.environ, "OMP_NUM_THREADS": str(args.threads), "MKL_NUM_THREADS": str(args.threads)}
    start = time.perf_counter()
    procs, runs = [], run_commands(args)
    for name, cmd in runs:
        log = open(out / f"{name}.log", "w")
        procs.append((name, subprocess.Popen(cmd, cwd=ROOT, env=env, stdout=log, stderr=subprocess.STDOUT), log))
    print(f"started {len(procs)} runs ({args.steps} steps each) on {args.device}; logs in {out}", flush=True)
    failed = []
    for name, proc, log in procs:
        if proc.wait() != 0:
            failed.append(name)
        log.close()
    if failed:
        print(f"failed: {failed} (see {', '.join(str(out / f'{n}.log') for n in failed)})", file=sys.stderr)
        return 1
    trained = time.perf_counter() - start
    combine = [sys.executable, str(ROOT / "scripts" / "ablate.py"), "--combine",
               *[str(out / name) for name, _ in runs], "--reference", REFERENCE,
               "--out", str(out / "combined")]
    done = subprocess.run(combine, cwd=ROOT, env=env, capture_output=True, text=True)
    print(done.stdout, end="")
    if done.returncode != 0:
        print(done.stderr[-3000:], file=sys.stderr)
        return 1
    minutes = (time.perf_counter() - start) / 60
    verdict = "within" if minutes <= args.budget_minutes else "over"
    print(f"\n{len(procs)} runs trained and evaluated in {trained / 60:.1f} min; {minutes:.1f} min in all, "
          f"{verdict} the {args.budget_minutes:g}-minute target")
    return 0


if __name__ == "__main__":
    sys.exit(main())
