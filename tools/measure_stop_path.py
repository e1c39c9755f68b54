"""What a stop has to fit into its grace (docs/cluster.md): one training step of the paper preset,
writing its ``last.pt``, and one validation sequence, on this machine.

    python tools/measure_stop_path.py --out /tmp/stop_path --frames 40 --height 96 --width 160

The training step is the loop's (forward at the recipe's iterations, loss, backward, clipping,
AdamW), batch 1 of ``--step-frames`` frames at ``--height`` x ``--width`` in fp32, the second of
two. ``last.pt`` is written the way the training loop writes it (:func:`ppmstereo.checkpoint.save_checkpoint`:
a temporary file, fsync, rename) with the full payload: the resolved config, the model, AdamW's
two moments for every trained tensor (after one step, so they exist), the schedule. Its size is
the recipe's; its time depends on the disk under ``--out`` (put it on the cluster's run.dir file
system to read the number that matters). The validation sequence is ``--frames`` frames of
random images through the evaluation's windowed inference (20-frame windows, stride 10, 20
iterations, fp32): the recipes validate 40-frame Dynamic Replica sequences at 720x1280, which a
2-core CPU cannot run in its memory, so the CPU number is at ``--height`` x ``--width`` and
scales with the pixel count; a GPU's number comes from ``tools/gpu_check.py``.
"""

from __future__ import annotations

import argparse
import json
import statistics
import tempfile
import time
from pathlib import Path
from typing import Optional

ROOT = Path(__file__).resolve().parents[1]


def measure_step_and_save(out: Path, repeats: int, frames: int, height: int, width: int) -> dict:
    """Two training steps of the paper preset at ``frames`` x ``height`` x ``width`` (batch 1,
    fp32; the second is timed), then its ``last.pt`` written ``repeats`` times."""
    import torch
    from omegaconf import OmegaConf

    from ppmstereo.checkpoint import save_checkpoint
    from ppmstereo.training.memory_estimate import random_clip, take_training_steps, training_parts
    from ppmstereo.training.optim import build_scheduler

    cfg = _recipe()
    torch.manual_seed(0)
    model, optimizer, loss_fn = training_parts(cfg)
    clip = random_clip(1, frames, height, width)
    take_training_steps(model, optimizer, loss_fn, cfg, clip, amp="none", steps=1)  # AdamW's moments exist
    start = time.perf_counter()
    take_training_steps(model, optimizer, loss_fn, cfg, clip, amp="none", steps=1)
    step_seconds = time.perf_counter() - start
    scheduler = build_scheduler(optimizer, cfg.train.lr, cfg.train.steps, cfg.train.pct_start)
    payload = {
        "config": OmegaConf.to_container(cfg, resolve=True), "model": model.state_dict(),
        "optimizer": optimizer.state_dict(),
        "scheduler": {k: v for k, v in scheduler.state_dict().items() if not callable(v)},
        "step": 2, "data_position": {"epoch": 0, "index": 2},
    }
    seconds = []
    with tempfile.TemporaryDirectory(dir=out) as tmp:
        for _ in range(repeats):
            start = time.perf_counter()
            path = save_checkpoint(Path(tmp) / "last.pt", payload)
            seconds.append(time.perf_counter() - start)
        size = path.stat().st_size
    return {"train_step_seconds": step_seconds, "train_step_size": [1, frames, height, width],
            "last_pt_bytes": size, "last_pt_mib": size / 2**20, "save_seconds": seconds,
            "save_seconds_median": statistics.median(seconds)}


def _recipe():
    from ppmstereo.config import load_config

    return load_config(str(ROOT / "configs" / "train" / "dr_sceneflow.yaml"))


def measure_validation(frames: int, height: int, width: int) -> dict:
    import torch

    from ppmstereo.evaluation.inference import windowed_inference
    from ppmstereo.networks import build_model

    cfg = _recipe()
    torch.manual_seed(0)
    model = build_model(cfg.model).eval()
    left = torch.rand(frames, 3, height, width) * 255
    right = left.roll(-4, dims=-1)
    start = time.perf_counter()
    with torch.no_grad():
        windowed_inference(model, left, right, kernel_size=cfg.eval.kernel_size, stride=cfg.eval.stride,
                           iters=cfg.model.test_iters, windows=cfg.eval.windows, amp="none")
    return {"validation_sequence_seconds": time.perf_counter() - start, "frames": frames,
            "height": height, "width": width, "iters": cfg.model.test_iters}


def parse_args(argv: Optional[list[str]] = None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--out", default=tempfile.gettempdir(), help="directory to write last.pt in")
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--frames", type=int, default=40, help="validation sequence length")
    p.add_argument("--step-frames", type=int, default=5, help="training clip length (the recipes' T)")
    p.add_argument("--height", type=int, default=96)
    p.add_argument("--width", type=int, default=160)
    p.add_argument("--skip-validation", action="store_true")
    return p.parse_args(argv)


def main(argv: Optional[list[str]] = None) -> dict:
    from ppmstereo.machine import machine_summary

    args = parse_args(argv)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    result = {"machine": machine_summary(),
              **measure_step_and_save(out, args.repeats, args.step_frames, args.height, args.width)}
    if not args.skip_validation:
        result.update(measure_validation(args.frames, args.height, args.width))
    print(json.dumps(result, indent=2))
    return result


if __name__ == "__main__":
    main()
