"""One prepared check of the GPU path, cheapest first, its JSON written after every step.

    python tools/gpu_check.py --out gpu_check.json                 # on a GPU machine
    python tools/gpu_check.py --device cpu --preset ppmstereo_tiny --height 64 --width 128 \
        --batches 1 --out /tmp/gpu_check.json                         # the same steps, tiny, on a CPU

A GPU may be lent for a few minutes, start-up included, so the checks run in this order and the
JSON file (``--out``) is rewritten after each, with what is done so far:

1. ``machine``: the device, its name and memory, torch and CUDA versions.
2. ``sdpa``: for every memory policy, one read-out-sized attention call with the head sizes the
   model's read-out uses (``fused_head_size``), tried under each SDPA backend alone (flash,
   memory-efficient, math): which backends accept it, and which one PyTorch picks by default
   (the fastest accepted one is the one that runs). On a CPU only the default call is made.
3. ``train_step``: one training step (bf16 autocast, AdamW) of ``--preset`` at ``--height`` x
   ``--width``, T = ``--frames``, for each batch size of ``--batches``: peak memory (CUDA's
   ``max_memory_allocated``; on a CPU the process's peak RSS), the time of a second step, and
   the projected time of ``--steps`` steps on ``--gpus`` GPUs at that per-GPU batch beside the
   paper's 4.5 days on 8 A100s (batch 2 each).
4. ``validation_window``: one window of ``--window`` frames at ``--val-height`` x ``--val-width``
   (Dynamic Replica's 720 x 1280, padded), N = ``--val-iters``, fp32 against bf16: time of each,
   max |difference| of the disparities.
5. ``all_reduce``: with more than one GPU visible, an all-reduce of 256 MB across them (NCCL, one
   process per GPU) and its bus bandwidth; skipped otherwise, with the reason.

The ConvNeXt of the PPMStereo presets (and the VDA of ``ppmstereo_vda``) is randomly initialised
here (flagged in the JSON): the check measures memory and time, not accuracy. Exit status 0 when every step ran; the JSON says
which failed and why.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import sys
import time
import traceback
from pathlib import Path
from typing import Any, Callable, Optional

import torch
import torch.nn.functional as F

ROOT = Path(__file__).resolve().parents[1]
PAPER_DAYS, PAPER_STEPS, PAPER_GPUS = 4.5, 180_000, 8


def _peak_mib(device: torch.device) -> float:
    if device.type == "cuda":
        return torch.cuda.max_memory_allocated(device) / 2**20
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


def _sync(device: torch.device) -> None:
    if device.type == "cuda":
        torch.cuda.synchronize(device)


def machine(args: argparse.Namespace, device: torch.device) -> dict[str, Any]:
    out = {"device": str(device), "torch": torch.__version__, "cuda": torch.version.cuda,
           "gpus_visible": torch.cuda.device_count() if torch.cuda.is_available() else 0}
    if device.type == "cuda":
        props = torch.cuda.get_device_properties(device)
        out.update(name=props.name, memory_gib=round(props.total_memory / 2**30, 1))
    else:
        from ppmstereo.machine import cpu_identity

        out["name"] = cpu_identity()
    return out


def sdpa(args: argparse.Namespace, device: torch.device) -> dict[str, Any]:
    """Which SDPA backends accept each policy's read-out call."""
    from ppmstereo.config import load_config
    from ppmstereo.memory import policy_entries
    from ppmstereo.memory.readout import attend

    cfg = load_config(str(ROOT / "configs" / "model" / f"{args.preset}.yaml")).model
    d, c, k = cfg.memory.qk_dim, cfg["update"].motion_dim, cfg.memory.k
    h, w = args.height // 4, args.width // 4
    dtype = torch.bfloat16 if device.type == "cuda" else torch.float32
    out = {}
    for entry in policy_entries():
        policy, selector = entry.name, entry.load()
        if selector is None:
            continue
        n = args.frames
        q = torch.randn(n, h * w, d, device=device, dtype=dtype)
        kk = torch.randn(n, k, h * w, d, device=device, dtype=dtype)
        v = torch.randn(n, k, h * w, c, device=device, dtype=dtype)
        # what the selector declares it hands the read-out (ppmstereo/memory/base.py)
        valid = torch.ones(n, k, dtype=torch.bool, device=device) if selector.needs_valid else None
        with_mass = selector.needs_mass
        row: dict[str, Any] = {}
        if device.type == "cuda":
            from torch.nn.attention import SDPBackend, sdpa_kernel

            for name, backend in (("flash", SDPBackend.FLASH_ATTENTION), ("efficient", SDPBackend.EFFICIENT_ATTENTION),
                                  ("math", SDPBackend.MATH)):
                try:
                    with sdpa_kernel(backend):
                        attend(q, kk, v, valid=valid, with_mass=with_mass)
                    row[name] = True
                except RuntimeError as exc:
                    row[name] = f"refused: {str(exc).splitlines()[0][:120]}"
        t0 = time.perf_counter()
        attend(q, kk, v, valid=valid, with_mass=with_mass)
        _sync(device)
        row["default_ms"] = round(1000 * (time.perf_counter() - t0), 2)
        out[policy] = row
    return out


def _model(args: argparse.Namespace, device: torch.device) -> tuple[torch.nn.Module, Any]:
    from ppmstereo.config import load_config
    from ppmstereo.networks import build_model

    cfg = load_config(str(ROOT / "configs" / "model" / f"{args.preset}.yaml"))
    torch.manual_seed(0)
    return build_model(cfg.model).to(device), cfg


def train_step(args: argparse.Namespace, device: torch.device) -> dict[str, Any]:
    from ppmstereo.losses import build_loss
    from ppmstereo.runtime import autocast
    from ppmstereo.training.optim import build_optimizer

    model, cfg = _model(args, device)
    model.train()
    loss_fn = build_loss(cfg.loss)
    opt = build_optimizer(model, 3e-4)
    amp = "bf16" if device.type == "cuda" or args.cpu_bf16 else "none"
    out: dict[str, Any] = {"preset": args.preset, "amp": amp, "size": [args.frames, args.height, args.width],
                           "iters": cfg.model.train_iters, "convnext_random_init": "convnext" in cfg.model.context.kind,
                           "vda_random_init": cfg.model.encoder.kind == "vda_fpn"}

    def step(batch: int) -> None:
        left = torch.rand(batch, args.frames, 3, args.height, args.width, device=device) * 255
        gt = torch.rand(batch, args.frames, 1, args.height, args.width, device=device) * 20
        with autocast(device, amp):
            pred = model(left, left.roll(-4, dims=-1), iters=cfg.model.train_iters)
        loss, _ = loss_fn([p.float() for p in pred.predictions], [c.float() for c in pred.confidences], gt, gt > 0)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()

    for batch in args.batches:
        if device.type == "cuda":
            torch.cuda.empty_cache()
            torch.cuda.reset_peak_memory_stats(device)
        step(batch)  # first: allocator, kernels
        _sync(device)
        t0 = time.perf_counter()
        step(batch)
        _sync(device)
        secs = time.perf_counter() - t0
        days = secs * args.steps * (PAPER_GPUS * 2) / (args.gpus * batch) / 86400 if batch else float("nan")
        out[f"batch_{batch}"] = {
            "peak_mib": round(_peak_mib(device), 1), "step_s": round(secs, 3),
            "projected_days": round(days, 2),
            "projection": f"{args.steps} steps of {PAPER_GPUS} x 2 clips on {args.gpus} GPU(s) at batch {batch} "
                          f"each (the paper: {PAPER_DAYS} days on {PAPER_GPUS} A100s)",
        }
        _write(args, {"train_step": out})
    return out


def validation_window(args: argparse.Namespace, device: torch.device) -> dict[str, Any]:
    from ppmstereo.evaluation.inference import windowed_inference

    model, _ = _model(args, device)
    left = torch.rand(args.window, 3, args.val_height, args.val_width, device=device) * 255
    right = left.roll(-4, dims=-1)
    out: dict[str, Any] = {"frames": args.window, "size": [args.val_height, args.val_width], "iters": args.val_iters}
    preds = {}
    for amp in ("none", "bf16"):
        if device.type == "cuda":
            torch.cuda.reset_peak_memory_stats(device)
        t0 = time.perf_counter()
        preds[amp] = windowed_inference(model, left, right, kernel_size=args.window, iters=args.val_iters, amp=amp)
        _sync(device)
        out[amp] = {"seconds": round(time.perf_counter() - t0, 2), "peak_mib": round(_peak_mib(device), 1)}
    out["max_abs_diff_px"] = float((preds["none"] - preds["bf16"]).abs().max())
    return out


def all_reduce(args: argparse.Namespace, device: torch.device) -> dict[str, Any]:
    n = torch.cuda.device_count() if torch.cuda.is_available() else 0
    if device.type != "cuda" or n < 2:
        return {"skipped": f"{n} GPU(s) visible; an all-reduce needs at least 2"}
    import torch.multiprocessing as mp

    queue = mp.get_context("spawn").SimpleQueue()
    mp.spawn(_all_reduce_worker, args=(n, queue), nprocs=n, join=True)
    return queue.get()


def _all_reduce_worker(rank: int, world: int, queue: Any) -> None:
    import torch.distributed as dist

    os.environ.setdefault("MASTER_ADDR", "127.0.0.1")
    os.environ.setdefault("MASTER_PORT", "29533")
    dist.init_process_group("nccl", rank=rank, world_size=world)
    torch.cuda.set_device(rank)
    x = torch.ones(64 * 2**20, device="cuda")  # 256 MB of fp32
    dist.all_reduce(x)
    torch.cuda.synchronize()
    t0 = time.perf_counter()
    for _ in range(5):
        dist.all_reduce(x)
    torch.cuda.synchronize()
    secs = (time.perf_counter() - t0) / 5
    if rank == 0:
        bus = 2 * (world - 1) / world * x.numel() * 4 / secs / 1e9
        queue.put({"gpus": world, "seconds": round(secs, 4), "bus_gb_per_s": round(bus, 1)})
    dist.destroy_process_group()


STEPS: tuple[tuple[str, Callable[[argparse.Namespace, torch.device], dict]], ...] = (
    ("machine", machine), ("sdpa", sdpa), ("train_step", train_step),
    ("validation_window", validation_window), ("all_reduce", all_reduce),
)
_RESULT: dict[str, Any] = {}


def _write(args: argparse.Namespace, partial: Optional[dict] = None) -> None:
    data = {**_RESULT, **(partial or {})}
    tmp = Path(args.out).with_suffix(".tmp")
    tmp.write_text(json.dumps(data, indent=1))
    os.replace(tmp, args.out)


def parse_args(argv: Optional[list[str]] = None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--out", default="gpu_check.json")
    p.add_argument("--device", default="cuda", help="cuda (default) or cpu (the tiny rehearsal)")
    p.add_argument("--preset", default="ppmstereo", help="a configs/model/ preset name")
    p.add_argument("--frames", type=int, default=5)
    p.add_argument("--height", type=int, default=320)
    p.add_argument("--width", type=int, default=512)
    p.add_argument("--batches", type=int, nargs="+", default=[1, 2])
    p.add_argument("--steps", type=int, default=PAPER_STEPS)
    p.add_argument("--gpus", type=int, default=PAPER_GPUS, help="GPUs of the projected run")
    p.add_argument("--window", type=int, default=20)
    p.add_argument("--val-height", type=int, default=736)
    p.add_argument("--val-width", type=int, default=1280)
    p.add_argument("--val-iters", type=int, default=20)
    p.add_argument("--cpu-bf16", action="store_true", help="on a CPU, also train under bf16 autocast")
    p.add_argument("--only", nargs="+", choices=[s for s, _ in STEPS], help="run these steps only")
    return p.parse_args(argv)


def main(argv: Optional[list[str]] = None) -> int:
    args = parse_args(argv)
    from ppmstereo.runtime import resolve_device

    device = resolve_device(args.device, option="--device")
    failed = []
    for name, fn in STEPS:
        if args.only and name not in args.only:
            continue
        t0 = time.perf_counter()
        try:
            _RESULT[name] = fn(args, device)
        except Exception as exc:  # noqa: BLE001 - recorded, the next step still runs
            _RESULT[name] = {"error": f"{type(exc).__name__}: {str(exc).splitlines()[0] if str(exc) else ''}",
                             "traceback": traceback.format_exc(limit=3)}
            failed.append(name)
        _RESULT[name + "_seconds"] = round(time.perf_counter() - t0, 1)
        _write(args)
        print(f"[gpu_check] {name}: {'failed' if name in failed else 'done'} in {_RESULT[name + '_seconds']} s",
              file=sys.stderr, flush=True)
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
