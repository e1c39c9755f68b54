"""Train PPMStereo: ``python train.py [--config FILE] [key=value ...]``.

With no arguments this trains the tiny preset on the embedded synthetic dataset on the CPU.
Re-running the same command resumes from ``<run.dir>/<run.name>/checkpoints/last.pt``.
Multi-GPU / multi-node: launch with ``torchrun`` (see ``configs/train/sceneflow.yaml``).
``--dry-run`` prints the recipe's data mixture, global batch, clips seen and projected wall time
(``ppmstereo/training/dry_run.py``) and exits. ``--status`` prints the state of the run these
arguments name, ``STATE STEP STEPS JOB_ID RESTART PATH`` (from ``<run dir>/status.json``, whose
path is the last field; ``none 0 0 - 0 PATH`` before its first start), for job scripts
(``scripts/slurm/``), and exits.
"""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path
from typing import Optional, Sequence

from ppmstereo.cli import parse_config, run_cli

# Next to this script, so `python path/to/train.py` works from any directory.
DEFAULT_CONFIG = str(Path(__file__).resolve().parent / "configs" / "train" / "synthetic.yaml")


def _options(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--dry-run", action="store_true", help="print the recipe's data, batch and time; exit")
    parser.add_argument("--estimate-memory", action="store_true",
                        help="--dry-run: also estimate a training step's memory per GPU (minutes at the paper's size)")
    parser.add_argument("--status", action="store_true", help="print the run's state and step; exit")
    parser.add_argument("--gpus", type=int, default=int(os.environ.get("WORLD_SIZE", 8)),
                        help="--dry-run: processes the run will use (default: WORLD_SIZE, else 8 as the paper)")


def main(argv: Optional[Sequence[str]] = None) -> None:
    """Parse the config and train; the run directory is printed at the end."""
    argv = list(sys.argv[1:] if argv is None else argv)
    cfg, _, args = parse_config(argv, DEFAULT_CONFIG, description=__doc__.splitlines()[0], add_options=_options)
    if args.status:
        from ppmstereo.run_status import status_line

        print(status_line(Path(cfg.run.dir) / cfg.run.name))
        return
    if args.dry_run:
        from ppmstereo.training.dry_run import check_launch, plan_recipe, print_plan

        print_plan(plan_recipe(cfg, gpus=args.gpus))
        for line in check_launch(cfg, gpus=args.gpus):  # raises on what the job would die of
            print(line)
        if args.estimate_memory:
            from ppmstereo.training.dry_run import estimate_step_memory

            print(estimate_step_memory(cfg, gpus=args.gpus))
        return
    from ppmstereo.training import run_training

    run_dir = run_training(cfg, command=["python", "train.py", *argv])
    if os.environ.get("RANK", "0") == "0":
        print(f"run directory: {run_dir}")


if __name__ == "__main__":
    run_cli(main)
