"""Profile PPMStereo: parameters, multiply-accumulates, forward time, peak memory, arithmetic rate.

    python tools/profile_model.py --config configs/model/ppmstereo.yaml \
        --height 128 --width 256 --frames 5 --iters 10
    python tools/profile_model.py --config configs/model/ppmstereo.yaml --memory-scaling
    python tools/profile_model.py --config configs/train/sceneflow.yaml --train-memory \
        --height 320 --width 512 --frames 5 --batches 1 2 --amps bf16 none

MACs come from ``torch.utils.flop_counter.FlopCounterMode`` (MAC = FLOP / 2; convolutions,
matmuls and attention; element-wise ops are not counted). Timing: eval mode, ``torch.no_grad``,
fp32, median of ``--runs`` forwards after ``--warmup``. The arithmetic rate is compared with a
2048 x 2048 fp32 matmul measured in the same process. ``--memory-scaling`` counts the memory
read-out alone (on the meta device: exact MACs, no compute) for growing T, K-frame PPM against
attending to all T frames. ``--train-memory`` estimates the peak memory of one training step
(``--eval-memory``: one evaluation window) without running it, on fake tensors
(``ppmstereo/training/memory_estimate.py``; what it does not count is listed there);
``--measure`` also runs the step for real on this CPU and prints the process's peak RSS growth
beside the estimate.
"""

from __future__ import annotations

import argparse
import json
import re
import subprocess
import sys
import resource
import statistics
import time
from pathlib import Path
from typing import Optional

import torch
import torch.utils.flop_counter as fc

from ppmstereo.config import load_config
from ppmstereo.machine import rss_mib
from ppmstereo.runtime import resolve_device
from ppmstereo.memory import build_memory
from ppmstereo.model import SCALES
from ppmstereo.networks import build_model

# The CPU flash-attention kernel has no FLOP formula in torch's registry (it would count as 0).
if torch.ops.aten._scaled_dot_product_flash_attention_for_cpu not in fc.flop_registry:

    @fc.register_flop_formula(torch.ops.aten._scaled_dot_product_flash_attention_for_cpu)
    def _sdpa_cpu_flop(query_shape, key_shape, value_shape, *args, out_shape=None, **kwargs) -> int:
        return fc.sdpa_flop_count(query_shape, key_shape, value_shape)


def parse_args(argv: Optional[list[str]] = None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--config", default="configs/model/ppmstereo.yaml")
    p.add_argument("--height", type=int, default=128)
    p.add_argument("--width", type=int, default=256)
    p.add_argument("--frames", type=int, default=5)
    p.add_argument("--iters", type=int, default=10)
    p.add_argument("--batch", type=int, default=1)
    p.add_argument("--runs", type=int, default=3)
    p.add_argument("--warmup", type=int, default=1)
    p.add_argument("--threads", type=int, default=None, help="torch CPU threads (default: torch's)")
    p.add_argument("--device", default="auto", help="auto | cpu | cuda")
    p.add_argument("--memory-scaling", action="store_true", help="memory read-out MACs vs T")
    p.add_argument("--scaling-frames", type=int, nargs="+", default=[5, 10, 20, 40])
    p.add_argument("--train-memory", action="store_true", help="estimate a training step's peak memory")
    p.add_argument("--eval-memory", action="store_true", help="estimate an evaluation window's peak memory")
    p.add_argument("--batches", type=int, nargs="+", default=[1], help="--train-memory: batch sizes")
    p.add_argument("--amps", nargs="+", default=["bf16"], help="--*-memory: none | bf16")
    p.add_argument("--no-ddp", action="store_true", help="--train-memory: leave out DDP's gradient buckets")
    p.add_argument("--measure", action="store_true", help="--train-memory: also run the step here (CPU RSS)")
    p.add_argument("--compile-backend", help="time training steps eager, then under torch.compile(backend=...)")
    p.add_argument("--measure-worker", action="store_true", help=argparse.SUPPRESS)
    p.add_argument("overrides", nargs="*", help="config key=value overrides")
    return p.parse_args(argv)


def count_macs(fn) -> tuple[float, dict[str, float]]:
    """Run ``fn()`` under a FLOP counter; returns total MACs and MACs per module name."""
    with fc.FlopCounterMode(display=False) as counter:
        fn()
    per_module = {name: sum(ops.values()) / 2 for name, ops in counter.get_flop_counts().items()}
    return counter.get_total_flops() / 2, per_module


def matmul_rate(device: torch.device, n: int = 2048, repeats: int = 5) -> float:
    """Best-of-``repeats`` GMAC/s of an n x n fp32 matmul."""
    a, b = torch.randn(n, n, device=device), torch.randn(n, n, device=device)
    best = float("inf")
    for _ in range(repeats + 1):
        _sync(device)
        t0 = time.perf_counter()
        a @ b
        _sync(device)
        best = min(best, time.perf_counter() - t0)
    return n**3 / best / 1e9


def _sync(device: torch.device) -> None:
    if device.type == "cuda":
        torch.cuda.synchronize(device)


def _breakdown(per_module: dict[str, float]) -> list[tuple[str, float]]:
    """MACs per part of the model (feature_encoder, update_blocks.2, memories.0, ...).

    The counter records modules whose ``forward`` ran; a container such as an update block is
    never called itself, so each part sums its outermost recorded descendants.
    """
    names = [n for n in per_module if n.count(".") >= 1]  # drop "Global" and the root
    outer = [n for n in names if not any(n.startswith(m + ".") for m in names if m != n)]
    groups: dict[str, float] = {}
    for name in outer:
        parts = name.split(".")[1:]
        key = ".".join(parts[:2]) if parts[0] in ("update_blocks", "memories") else parts[0]
        groups[key] = groups.get(key, 0.0) + per_module[name]
    return sorted(groups.items(), key=lambda r: -r[1])


def profile(args: argparse.Namespace, device: torch.device) -> None:
    cfg = load_config(args.config, args.overrides)
    torch.manual_seed(0)
    model = build_model(cfg.model).to(device).eval()
    shape = (args.batch, args.frames, 3, args.height, args.width)
    left = torch.rand(shape, device=device) * 255
    right = torch.roll(left, shifts=-4, dims=-1)
    print(f"config      {args.config} {' '.join(args.overrides)}")
    print(f"input       B={args.batch} T={args.frames} {args.height}x{args.width}, iters={args.iters}, "
          f"device={device}, threads={torch.get_num_threads()}, torch {torch.__version__}")
    print(f"parameters  {model.num_parameters() / 1e6:.2f} M")

    def forward():
        with torch.no_grad():
            return model(left, right, iters=args.iters)

    # Count on the meta device: the same operators and shapes, no arithmetic (exact and instant).
    meta_model = build_model(cfg.model).to("meta").eval()
    with torch.device("meta"):
        meta_left = torch.empty(shape)

        def meta_forward():
            with torch.no_grad():
                meta_model(meta_left, meta_left, iters=args.iters)

        total, per_module = count_macs(meta_forward)
    mem_macs = sum(m for n, m in per_module.items() if re.search(r"\.memories\.\d+$", n))
    print(f"MACs        {total / 1e9:.1f} GMAC per clip, {total / 1e9 / args.frames / args.batch:.1f} per frame "
          f"(memory read-out {mem_macs / 1e9:.1f} GMAC)")
    for name, macs in _breakdown(per_module):
        print(f"  {name:<24s} {macs / 1e9:8.2f} GMAC  {100 * macs / total:5.1f} %")

    for _ in range(args.warmup):  # noqa: B007
        forward()
    if device.type == "cuda":
        torch.cuda.reset_peak_memory_stats(device)
    times = []
    for _ in range(args.runs):
        _sync(device)
        t0 = time.perf_counter()
        forward()
        _sync(device)
        times.append(time.perf_counter() - t0)
    t = statistics.median(times)
    print(f"time        {t:.3f} s per clip, {1000 * t / args.frames / args.batch:.1f} ms per frame "
          f"(median of {args.runs}: {', '.join(f'{x:.2f}' for x in times)})")
    if device.type == "cuda":
        print(f"peak memory {torch.cuda.max_memory_allocated(device) / 2**20:.0f} MiB (CUDA max_memory_allocated)")
    else:
        rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024  # KiB on Linux
        print(f"peak memory {rss:.0f} MiB (process max RSS)")
    rate = total / t / 1e9
    ref = matmul_rate(device)
    print(f"rate        {rate:.1f} GMAC/s = {100 * rate / ref:.0f} % of a 2048^2 fp32 matmul ({ref:.1f} GMAC/s)")


def memory_scaling(args: argparse.Namespace) -> None:
    """Memory read-out MACs per clip vs T: PPM with K frames against attending to all T frames."""
    cfg = load_config(args.config, args.overrides)
    steps = (args.iters // 2, args.iters // 2, args.iters)
    c, d = cfg.model.context_dim, cfg.model["update"].motion_dim
    meta = torch.device("meta")
    print(f"memory read-out MACs per clip ({args.height}x{args.width}, iters={args.iters}: "
          f"{steps} at 1/{SCALES}), qk_dim={cfg.model.memory.qk_dim}")
    print(f"{'T':>4s} {'ppm K=' + str(cfg.model.memory.k):>16s} {'per frame':>10s} {'full (all T)':>14s} {'per frame':>10s}")
    for t in args.scaling_frames:
        row = []
        for policy in ("ppm", "full"):
            mcfg = load_config(args.config, [*args.overrides, f"model.memory.policy={policy}"]).model.memory
            memory = build_memory(mcfg, context_dim=c, value_dim=d).to(meta).eval()
            total = 0.0
            for stride, n in zip(SCALES, steps):
                h, w = args.height // stride, args.width // stride
                with torch.device(meta), torch.no_grad():
                    inp = torch.empty(1, t, c, h, w)
                    f = torch.empty(1, t, d, h, w)
                    u = torch.empty(1, t, 1, h, w)

                    def once():
                        keys = memory.prepare(inp)
                        state = memory.init_state(1, t, meta)
                        memory(f, memory.values(f), u, keys, state)

                    total += n * count_macs(once)[0]
            row += [total / 1e9, total / 1e9 / t]
        print(f"{t:4d} {row[0]:14.1f} G {row[1]:9.2f} G {row[2]:12.1f} G {row[3]:9.2f} G")
    print("per-frame cost is flat in T for PPM (each query reads K frames) and linear in T for full.")


def measure_worker(args: argparse.Namespace) -> dict:
    """Two real CPU training steps as the estimator traces them; the peak RSS growth (MiB)."""
    from ppmstereo.training.memory_estimate import random_clip, take_training_steps, training_parts

    cfg = load_config(args.config, args.overrides)
    before = rss_mib()
    torch.manual_seed(0)
    model, optimizer, loss_fn = training_parts(cfg)
    clip = random_clip(args.batches[0], args.frames, args.height, args.width)
    take_training_steps(model, optimizer, loss_fn, cfg, clip, args.amps[0])
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    return {"rss_growth_mib": peak - before}


def _measure(args: argparse.Namespace, batch: int, amp: str) -> float:
    cmd = [sys.executable, str(Path(__file__).resolve()), "--measure-worker", "--config", args.config,
           "--height", str(args.height), "--width", str(args.width), "--frames", str(args.frames),
           "--batches", str(batch), "--amps", amp, *args.overrides]
    done = subprocess.run(cmd, capture_output=True, text=True, check=True)
    return json.loads(done.stdout.strip().splitlines()[-1])["rss_growth_mib"]


def compile_cost(args: argparse.Namespace) -> dict:
    """Training-step times eager (3) and compiled with ``--compile-backend`` (4; the first compiles)."""
    from ppmstereo.losses import build_loss

    cfg = load_config(args.config, args.overrides)
    torch.manual_seed(0)
    model = build_model(cfg.model).train()
    loss_fn = build_loss(cfg.loss)
    shape = (args.batches[0], args.frames, 3, args.height, args.width)
    left = torch.rand(shape) * 255
    gt = torch.full((shape[0], shape[1], 1, *shape[3:]), 2.0)

    def step(m: torch.nn.Module) -> float:
        t0 = time.perf_counter()
        out = m(left, left.roll(-2, dims=-1), iters=cfg.model.train_iters)
        loss_fn(out.predictions, out.confidences, gt, torch.ones_like(gt))[0].backward()
        return time.perf_counter() - t0

    from ppmstereo.runtime import flush_denormals

    with flush_denormals(cfg.train.flush_denormal):  # as the training loop runs on a CPU
        eager = [step(model) for _ in range(3)]
        compiled_model = torch.compile(model, backend=args.compile_backend)
        compiled = [step(compiled_model) for _ in range(4)]
    print(f"training step, T={args.frames} {args.height}x{args.width}, iters={cfg.model.train_iters}, "
          f"threads={torch.get_num_threads()}: eager {', '.join(f'{t:.2f}' for t in eager)} s; "
          f"{args.compile_backend} {', '.join(f'{t:.2f}' for t in compiled)} s (the first compiles)")
    return {"eager_s": eager, "compiled_s": compiled}


def memory_estimates(args: argparse.Namespace) -> list[dict]:
    """``--train-memory`` / ``--eval-memory``: one table row per (batch, precision)."""
    from ppmstereo.training.memory_estimate import estimate_inference_window, estimate_training_step

    cfg = load_config(args.config, args.overrides)
    what = "training step" if args.train_memory else "evaluation window"
    print(f"{what}: {args.config} {' '.join(args.overrides)}, T={args.frames} {args.height}x{args.width}, "
          f"iters={cfg.model.train_iters if args.train_memory else args.iters}; estimated on fake tensors, MiB")
    print(f"{'batch':>5s} {'amp':>5s} {'params':>8s} {'grads':>8s} {'AdamW':>8s} {'activ.':>9s} {'temps':>8s} "
          f"{'DDP':>7s} {'total':>9s}" + (f" {'CPU RSS':>9s}" if args.measure else ""))
    rows = []
    for batch in args.batches if args.train_memory else [1]:
        for amp in args.amps:
            t0 = time.perf_counter()
            if args.train_memory:
                est = estimate_training_step(cfg, args.height, args.width, args.frames, batch, amp, ddp=not args.no_ddp)
            else:
                est = estimate_inference_window(cfg, args.height, args.width, args.frames, amp, iters=args.iters)
            row = {"batch": batch, "amp": amp, **est.as_dict(), "trace_s": time.perf_counter() - t0}
            if args.measure and args.train_memory:
                row["cpu_rss_growth_mib"] = _measure(args, batch, amp)
            rows.append(row)
            print(f"{batch:5d} {amp:>5s} {est.parameters_mib:8.0f} {est.gradients_mib:8.0f} {est.optimizer_mib:8.0f} "
                  f"{est.activations_mib:9.0f} {est.temporaries_mib:8.0f} {est.ddp_buckets_mib:7.0f} "
                  f"{est.total_mib:9.0f}" + (f" {row['cpu_rss_growth_mib']:9.0f}" if "cpu_rss_growth_mib" in row else ""),
                  flush=True)
    return rows


def main(argv: Optional[list[str]] = None) -> None:
    args = parse_args(argv)
    if args.threads:
        torch.set_num_threads(args.threads)
    if args.measure_worker:
        print(json.dumps(measure_worker(args)))
        return
    if args.compile_backend:
        compile_cost(args)
        return
    if args.train_memory or args.eval_memory:
        memory_estimates(args)
        return
    if args.memory_scaling:
        memory_scaling(args)
        return
    profile(args, resolve_device(args.device, option="--device"))


if __name__ == "__main__":
    main()
