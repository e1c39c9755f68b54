"""Speed, side by side: our released-network presets against the released code, on one input.

    python tools/bench_released.py --released-ppm PPM_CLONE --released-ds DS_CLONE \
        --released-site SITE_DIR

For each network (``ppmstereo_official`` against cocowy1/PPMStereo @69e9e5e, ``dynamicstereo``
against facebookresearch/dynamic_stereo @c5077aa) it makes the equivalence rule's weights from the
manifest (``ppmstereo.convert.rule_weights``, seed 0), writes them as a released-format file,
converts that file to ours (``ppmstereo.convert.api.convert_checkpoint``) and then starts two
fresh Python processes, one for our model and one for the released model, each loaded once. The
released model is built with the constructor arguments of the released checkpoints and loads the
same file by name with ``strict=True``, nothing removed. Both see the same clip: a smooth random
colour texture panning 2 px per frame at 6 px disparity with a square at 12 px disparity moving
3 px per frame (``--frames`` x ``--height`` x ``--width``, default 5 x 128 x 256), batch 1, fp32,
eval mode, ``torch.no_grad``, ``--iters`` N = 10, torch's default thread count unless ``--threads``.
Only one process computes at a time: each runs its first (counted) forward and ``--warmup`` more,
then the ``--repeats`` timed forwards alternate between the sides (ours, released, released, ours,
...), each followed by a matmul measurement in the same process, so that a change in the machine's
load hits both sides alike.

Reported per network and side: parameters; MACs, counted the same way for both sides by
``torch.utils.flop_counter.FlopCounterMode`` on the first real forward (MAC = FLOP / 2;
convolutions, matmuls, einsum/bmm and attention; element-wise ops, ``grid_sample`` and
interpolation are not counted; the released PPMStereo's 3-D convex upsampling unfolds with a
one-hot ``conv3d`` (unfoldNd), which is counted); the median wall time of the timed forwards; the
rate in GMAC/s and as a share of a 2048 x 2048 fp32 matmul (median of the measurements in that
process); then the time ratio ours / released (of the medians, and the median of the per-round
ratios) and max |our disparity - released disparity| in px, the released output negated (it
predicts ``flow = -d``; ``test_mode=True`` returns the last prediction). Targets: official <=
0.75x, DynamicStereo <= 0.85x, outputs within 1e-3 px. ``--check`` exits 1 when one is missed.
``--breakdown`` adds, per side, the inclusive time of the outermost modules that ran (and of the
modules under them) and the operators with the most self time (two more forwards per side).

The released code runs from a scratch copy made at run time in a temporary folder (never from,
or into, this repository), with the changes it needs on a CPU and no others, as
``release_runner`` describes: SDPA in place of ``flash_attn``, fp32 (its bf16
casts removed), no pretrained-weight load from an absolute path; the real ``timm`` or a stand-in
(the report's first lines say which). The released side needs ``einops`` and ``unfoldNd``, which
are not ppmstereo dependencies (keep them out of the main environment)::

    pip install --target /tmp/bench_site einops unfoldNd

and pass ``--released-site /tmp/bench_site`` (or set ``PPMSTEREO_RELEASED_SITE``); that folder is
put on the path of the released processes only. The clones: ``--released-ppm`` /
``PPMSTEREO_RELEASED_PPM`` and ``--released-ds`` / ``PPMSTEREO_RELEASED_DS``.

Cost at the defaults: 5 forwards per side; on an idle 2-core CPU about 3-5 minutes in all, most
of it the released PPMStereo (~12 s a forward); on a loaded machine much longer (21 minutes with
``--breakdown`` at load average ~8). Scratch space: ~0.7 GB in a temporary folder, removed after.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import signal
import statistics
import subprocess
import sys
import queue
import tempfile
import threading
import time
from pathlib import Path
from typing import Any, Callable, Optional

import torch

from release_runner import (
    NETWORKS,
    RELEASED,
    TITLE,
    ReleaseError,
    StagedReleases,
    add_release_arguments,
    build_released,
    make_clip,
    released_final,
    released_roots,
)

ROOT = Path(__file__).resolve().parents[1]
from ppmstereo.machine import matmul_rate

from ppmstereo.spec import catalog

BenchError = ReleaseError  # this script's one-line errors

#: ours / released CPU time per architecture (its catalog entry's speed target)
TARGET_RATIO = {name: catalog.lookup("arch", name).info.speed_target for name in NETWORKS}
DISP_TOL = 1e-3  # px, max abs

# ---- measuring (used by the worker processes) ---------------------------------------------------


def _register_sdpa_cpu_flops() -> None:
    """The CPU flash-attention kernel has no FLOP formula in torch's registry (it would count 0)."""
    import torch.utils.flop_counter as fc

    op = torch.ops.aten._scaled_dot_product_flash_attention_for_cpu
    if op not in fc.flop_registry:

        @fc.register_flop_formula(op)
        def _sdpa_cpu_flop(query_shape, key_shape, value_shape, *args, out_shape=None, **kwargs) -> int:
            return fc.sdpa_flop_count(query_shape, key_shape, value_shape)


def count_macs(fn: Callable[[], Any]) -> tuple[float, Any]:
    """MACs of one call of ``fn`` (FlopCounterMode, MAC = FLOP / 2) and its result."""
    import torch.utils.flop_counter as fc

    _register_sdpa_cpu_flops()
    with fc.FlopCounterMode(display=False) as counter:
        result = fn()
    return counter.get_total_flops() / 2, result


def module_times(model: torch.nn.Module, fn: Callable[[], Any]) -> tuple[float, dict[str, float]]:
    """Wall time of one call of ``fn`` and the inclusive time of every module that ran."""
    times: dict[str, float] = {}
    starts: dict[str, list[float]] = {}
    handles = []
    for name, mod in model.named_modules():
        if not name:
            continue

        def pre(_m, _a, name=name):
            starts.setdefault(name, []).append(time.perf_counter())

        def post(_m, _a, _o, name=name):
            times[name] = times.get(name, 0.0) + time.perf_counter() - starts[name].pop()

        handles += [mod.register_forward_pre_hook(pre), mod.register_forward_hook(post)]
    try:
        t0 = time.perf_counter()
        fn()
        total = time.perf_counter() - t0
    finally:
        for h in handles:
            h.remove()
    return total, times


def _nearest_recorded_ancestor(name: str, recorded: set[str]) -> Optional[str]:
    parts = name.split(".")
    for i in range(len(parts) - 1, 0, -1):
        if ".".join(parts[:i]) in recorded:
            return ".".join(parts[:i])
    return None


def top_ops(fn: Callable[[], Any], n: int = 12) -> list[tuple[str, float, int]]:
    """(operator, self CPU seconds, calls) of the ``n`` operators with the most self time."""
    from torch.profiler import ProfilerActivity, profile

    with profile(activities=[ProfilerActivity.CPU]) as prof:
        fn()
    rows = sorted(prof.key_averages(), key=lambda e: -e.self_cpu_time_total)[:n]
    return [(e.key, e.self_cpu_time_total / 1e6, e.count) for e in rows]


Forward = Callable[[torch.Tensor, torch.Tensor], torch.Tensor]  # (left, right) -> disparity (B, T, 1, H, W)


def _ours(arch: str, work: Path, iters: int) -> tuple[torch.nn.Module, Forward]:
    from ppmstereo.model_loading import build_model_from_checkpoint

    model, _ = build_model_from_checkpoint(work / f"{arch}_ours.pt")
    model.eval()
    return model, lambda left, right: model(left, right, iters=iters).disparity


def _released(arch: str, work: Path, iters: int) -> tuple[torch.nn.Module, Forward]:
    net = build_released(arch, work / f"{arch}_released.pth")
    return net, released_final(arch, net, iters)


TAG = "@@bench "  # prefix of the worker's replies on stdout (anything else printed there is ignored)


def _reply(msg: dict[str, Any]) -> None:
    sys.__stdout__.write(TAG + json.dumps(msg) + "\n")
    sys.__stdout__.flush()


def worker(args: argparse.Namespace) -> None:
    """One side of one network, in its own fresh process, driven one command a line on stdin.

    ``count`` (the first forward, under the FLOP counter; saves the output), ``forward`` (one timed
    forward), ``matmul`` (the reference rate now), ``breakdown`` (two more forwards: per module,
    per operator), ``quit``. Each reply is one ``TAG``-prefixed JSON line on stdout.
    """
    work = Path(args.work)
    if args.threads:
        torch.set_num_threads(args.threads)
    try:
        build = _ours if args.worker == "ours" else _released
        model, run = build(args.arch, work, args.iters)
        clip = torch.load(work / "clip.pt")
        left, right = clip["left"], clip["right"]

        def forward() -> torch.Tensor:
            with torch.no_grad():
                return run(left, right)

        _reply({"params": sum(p.numel() for p in model.parameters()), "threads": torch.get_num_threads(),
                "torch": torch.__version__})
        while True:
            cmd = sys.stdin.readline().strip()
            if cmd in ("", "quit"):
                return
            if cmd == "count":
                macs, disparity = count_macs(forward)
                torch.save(disparity, work / f"{args.arch}_{args.worker}_disparity.pt")
                _reply({"macs": macs})
            elif cmd == "forward":
                t0 = time.perf_counter()
                forward()
                _reply({"s": time.perf_counter() - t0, "load": os.getloadavg()[0]})
            elif cmd == "matmul":
                _reply({"gmacs": matmul_rate()})
            elif cmd == "breakdown":
                total, per_module = module_times(model, forward)
                _reply({"total_s": total, "modules": per_module, "ops": top_ops(forward)})
            else:
                raise ValueError(f"unknown worker command {cmd!r}")
    except BaseException as e:  # noqa: BLE001 - reported to the driver, then re-raised
        _reply({"error": f"{type(e).__name__}: {e}"})
        raise


# ---- the driver ---------------------------------------------------------------------------------


class _Worker:
    """A worker process of one side, with a thread that collects its tagged replies."""

    def __init__(self, side: str, arch: str, args: argparse.Namespace, work: Path, env: dict[str, str]) -> None:
        cmd = [sys.executable, str(Path(__file__).resolve()), "--worker", side, "--arch", arch, "--work", str(work),
               "--iters", str(args.iters)]
        if args.threads:
            cmd += ["--threads", str(args.threads)]
        self.side, self.arch, self.timeout = side, arch, args.timeout
        self.stderr_path = work / f"{arch}_{side}.stderr"
        self._stderr = open(self.stderr_path, "w")
        self.proc = subprocess.Popen(cmd, env=env, cwd=str(work), stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                                     stderr=self._stderr, text=True, bufsize=1)
        self._replies: queue.Queue = queue.Queue()
        threading.Thread(target=self._collect, daemon=True).start()

    def _collect(self) -> None:
        for line in self.proc.stdout:
            if line.startswith(TAG):
                self._replies.put(json.loads(line[len(TAG):]))
        self._replies.put(None)  # the process closed its stdout: it ended

    def ask(self, cmd: Optional[str] = None) -> dict[str, Any]:
        """Send ``cmd`` (None: just wait for the next reply, e.g. the start-up one) and return the reply."""
        if cmd is not None:
            self.proc.stdin.write(cmd + "\n")
            self.proc.stdin.flush()
        try:
            msg = self._replies.get(timeout=self.timeout)
        except queue.Empty:
            raise BenchError(f"{TITLE[self.arch]}, {self.side} side: no answer to {cmd or 'start-up'} within "
                             f"{self.timeout:.0f} s (--timeout)") from None
        if msg is None or "error" in msg:
            self._stderr.flush()
            tail = "\n".join(self.stderr_path.read_text().strip().splitlines()[-15:])
            what = msg["error"] if msg else f"the process ended (exit {self.proc.wait()})"
            raise BenchError(f"{TITLE[self.arch]}, {self.side} side failed at {cmd or 'start-up'}: {what}\n{tail}")
        return msg

    def close(self, kill: bool = False) -> None:
        if self.proc.poll() is None and kill:
            self.proc.kill()
            self.proc.wait()
        if self.proc.poll() is None:
            try:
                self.proc.stdin.write("quit\n")
                self.proc.stdin.flush()
                self.proc.wait(timeout=60)
            except (OSError, subprocess.TimeoutExpired):
                self.proc.kill()
                self.proc.wait()
        self._stderr.close()


def _progress(msg: str) -> None:
    print(f"[bench {time.strftime('%H:%M:%S')}] {msg}", file=sys.stderr, flush=True)


def bench_network(arch: str, args: argparse.Namespace, work: Path, envs: dict[str, dict[str, str]]) -> dict[str, Any]:
    """Both sides of one network, each in its own process, their forwards interleaved.

    The processes start and load one after the other; then each runs its counted forward and
    its warm-ups, and the timed forwards alternate (ours, released, released, ours, ...), each
    followed by the matmul rate in that process, so a change of machine load hits both sides.
    """
    sides: dict[str, _Worker] = {}
    try:
        res: dict[str, dict[str, Any]] = {}
        for side in ("ours", "released"):
            _progress(f"{arch}: starting the {side} process")
            sides[side] = _Worker(side, arch, args, work, envs[side])
            res[side] = dict(sides[side].ask(), times=[], matmul=[], loads=[])
        for side in ("ours", "released"):
            _progress(f"{arch}: {side}: counted forward + {args.warmup} warm-up")
            res[side]["macs"] = sides[side].ask("count")["macs"]
            for _ in range(args.warmup):
                sides[side].ask("forward")
        for r in range(args.repeats):
            order = ("ours", "released") if r % 2 == 0 else ("released", "ours")
            for side in order:
                msg = sides[side].ask("forward")
                res[side]["times"].append(msg["s"])
                res[side]["loads"].append(msg["load"])
                res[side]["matmul"].append(sides[side].ask("matmul")["gmacs"])
            _progress(f"{arch}: round {r + 1}/{args.repeats}: ours {res['ours']['times'][-1]:.2f} s, released "
                      f"{res['released']['times'][-1]:.2f} s")
        if args.breakdown:
            for side in ("ours", "released"):
                _progress(f"{arch}: {side}: breakdown")
                res[side]["breakdown"] = sides[side].ask("breakdown")
    except BaseException:
        for w in sides.values():
            w.close(kill=True)
        raise
    for w in sides.values():
        w.close()
    for side in ("ours", "released"):
        res[side]["median_s"] = statistics.median(res[side]["times"])
        res[side]["matmul_gmacs"] = statistics.median(res[side]["matmul"])
    return res


HEADER = f"  {'side':<9s} {'params':>9s} {'GMAC':>8s} {'median':>9s} {'GMAC/s':>7s} {'vs matmul':>18s}   timed runs (s)"


def _line(name: str, r: dict[str, Any]) -> str:
    rate = r["macs"] / r["median_s"] / 1e9
    share = f"{100 * rate / r['matmul_gmacs']:.0f} % of {r['matmul_gmacs']:.0f}"
    runs = ", ".join(f"{t:.2f}" for t in r["times"])
    return (f"  {name:<9s} {r['params'] / 1e6:7.2f} M {r['macs'] / 1e9:8.1f} {r['median_s']:7.2f} s {rate:7.1f} "
            f"{share:>18s}   {runs}")


def _print_breakdown(name: str, r: dict[str, Any]) -> None:
    """The outermost modules that ran (a container such as a ModuleList never runs itself) and,
    under each, the next modules that ran, with inclusive times >= 1 % of the forward."""
    b = r["breakdown"]
    total, mods = b["total_s"], b["modules"]
    recorded = set(mods)
    parent = {n: _nearest_recorded_ancestor(n, recorded) for n in recorded}
    outer = [n for n in recorded if parent[n] is None]
    print(f"  {name}: one forward {total:.2f} s (module hooks on); inclusive times >= 1 %:")
    for k in sorted(outer, key=lambda n: -mods[n]):
        if mods[k] >= 0.01 * total:
            print(f"    {k:<44s} {mods[k]:7.2f} s {100 * mods[k] / total:5.1f} %")
            for c in sorted((c for c in recorded if parent[c] == k), key=lambda n: -mods[n]):
                if mods[c] >= 0.01 * total:
                    print(f"      {c:<42s} {mods[c]:7.2f} s {100 * mods[c] / total:5.1f} %")
    rest = total - sum(mods[n] for n in outer)
    print(f"    {'(outside modules: correlation, upsampling, glue)':<44s} {rest:7.2f} s {100 * rest / total:5.1f} %")
    print("    top operators by self time (torch.profiler, one more forward):")
    for op, s, calls in b["ops"]:
        print(f"      {op:<42s} {s:7.2f} s {calls:6d} calls")


def parse_args(argv: Optional[list[str]] = None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    add_release_arguments(p)
    p.add_argument("--frames", type=int, default=5)
    p.add_argument("--height", type=int, default=128)
    p.add_argument("--width", type=int, default=256)
    p.add_argument("--iters", type=int, default=10)
    p.add_argument("--repeats", type=int, default=3, help="timed forwards per side (median reported)")
    p.add_argument("--warmup", type=int, default=1, help="untimed forwards after the counted first one")
    p.add_argument("--threads", type=int, default=None, help="torch CPU threads (default: torch's)")
    p.add_argument("--seed", type=int, default=0, help="rule-weights seed (the clip uses seed 0)")
    p.add_argument("--breakdown", action="store_true", help="per-module and per-operator time of each side")
    p.add_argument("--json", help="also write the results here")
    p.add_argument("--keep", help="keep the scratch folder (weights, released copy, outputs) at this path")
    p.add_argument("--check", action="store_true", help="exit 1 if a time or output target is missed")
    p.add_argument("--timeout", type=float, default=1800.0, help="seconds to wait for any one step of a worker")
    p.add_argument("--worker", choices=("ours", "released"), help=argparse.SUPPRESS)
    p.add_argument("--arch", choices=NETWORKS, help=argparse.SUPPRESS)
    p.add_argument("--work", help=argparse.SUPPRESS)
    args = p.parse_args(argv)
    for name in ("frames", "repeats"):
        if getattr(args, name) < 1:
            p.error(f"--{name} must be >= 1")
    if args.iters < 2:  # the release runs N // 2 at 1/16 and 1/8 and fails with none there
        p.error(f"--iters must be >= 2 (the released code runs N // 2 iterations at 1/16 and 1/8); got {args.iters}")
    if args.warmup < 0:
        p.error("--warmup must be >= 0")
    if args.height % 32 or args.width % 32 or args.height < 32 or args.width < 32:
        p.error(f"--height and --width must be positive multiples of 32 (the released code does not pad); "
                f"got {args.height}x{args.width}")
    return args


def _terminate(signum: int, _frame: Any) -> None:
    raise SystemExit(128 + signum)  # unwinds: the workers are killed and the scratch folder removed


def drive(args: argparse.Namespace) -> int:
    signal.signal(signal.SIGTERM, _terminate)
    if hasattr(sys.stdout, "reconfigure"):
        sys.stdout.reconfigure(line_buffering=True)  # the table appears as each network finishes
    roots = released_roots(args)

    from ppmstereo.convert.api import ARCHS, convert_checkpoint
    from ppmstereo.convert.rule_weights import save_rule_checkpoint
    from ppmstereo.machine import machine_summary

    work = Path(args.keep).resolve() if args.keep else Path(tempfile.mkdtemp(prefix="bench_released_"))
    work.mkdir(parents=True, exist_ok=True)
    try:
        t_setup = time.perf_counter()
        staged = StagedReleases(work, roots, args.released_site)
        left, right = make_clip(args.frames, args.height, args.width)
        torch.save({"left": left, "right": right}, work / "clip.pt")
        for arch in args.networks:
            src = save_rule_checkpoint(ARCHS[arch].load_manifest(), work / f"{arch}_released.pth", seed=args.seed)
            convert_checkpoint(arch, src, work / f"{arch}_ours.pt")
        setup_s = time.perf_counter() - t_setup
        real_timm = staged.real_timm
        print(f"machine     {machine_summary(matmul_rate())}")
        print(f"input       B=1 T={args.frames} {args.height}x{args.width} (smooth texture, pan 2 px/frame, disparity "
              f"6 px + a 12 px square), iters={args.iters}, fp32, eval, no_grad, torch {torch.__version__}, "
              f"threads={args.threads or torch.get_num_threads()} of {os.cpu_count()} CPUs")
        print(f"weights     equivalence rule, seed {args.seed}; released side loads them with strict=True; "
              f"timm on the released side: {'timm' if real_timm else 'stand-in (trunc_normal_, DropPath)'}")
        print(f"time        one process per side, loaded once; after the counted forward and {args.warmup} "
              f"warm-up(s), {args.repeats} timed forwards each, alternating sides; median; setup {setup_s:.0f} s, "
              f"load average at start {os.getloadavg()[0]:.2f}")
        print("MACs        FlopCounterMode on the first real forward (conv, matmul, einsum/bmm, attention)")
        results: dict[str, Any] = {}
        failed = []
        envs = {"ours": staged.ours_env(ROOT)}
        for arch in args.networks:
            envs["released"] = staged.env(arch, tail=ROOT)
            res = bench_network(arch, args, work, envs)
            ours, released = res["ours"], res["released"]
            d_ours = torch.load(work / f"{arch}_ours_disparity.pt")
            d_rel = torch.load(work / f"{arch}_released_disparity.pt")
            if d_ours.shape != d_rel.shape:
                raise BenchError(f"{TITLE[arch]}: output shapes differ: ours {tuple(d_ours.shape)}, "
                                 f"released {tuple(d_rel.shape)}")
            diff = float((d_ours - d_rel).abs().max())
            ratio = ours["median_s"] / released["median_s"]
            paired = statistics.median(o / r for o, r in zip(ours["times"], released["times"]))
            target = TARGET_RATIO[arch]
            ok_t, ok_d = ratio <= target, diff <= DISP_TOL
            if not (ok_t and ok_d):
                failed.append(arch)
            results[arch] = {"ours": ours, "released": released, "ratio": ratio, "paired_ratio": paired,
                             "max_abs_px": diff, "released_commit": staged.commits[arch]}
            print(f"\n{TITLE[arch]} (ours: configs/model/{arch}.yaml; released: {RELEASED[arch]['cls']} at "
                  f"{results[arch]['released_commit']})")
            print(HEADER)
            print(_line("ours", ours))
            print(_line("released", released))
            loads = ours["loads"] + released["loads"]
            print(f"  ours/released time {ratio:.3f}x (median of the per-round ratios {paired:.3f}x; target <= "
                  f"{target}x: {'met' if ok_t else 'MISSED'})")
            print(f"  max |d_ours - d_released| {diff:.2e} px (target <= {DISP_TOL:g}: {'met' if ok_d else 'MISSED'}); "
                  f"load average during the timed forwards {min(loads):.1f}-{max(loads):.1f}")
            if args.breakdown:
                _print_breakdown("ours", ours)
                _print_breakdown("released", released)
        if args.json:
            Path(args.json).write_text(json.dumps(results, indent=1))
        print(f"\n{'summary':<28s} {'ours/released':>13s} {'target':>8s} {'max |d diff| px':>16s}")
        for arch, r in results.items():
            v_time = "met" if r["ratio"] <= TARGET_RATIO[arch] else "MISSED"
            v_out = "met" if r["max_abs_px"] <= DISP_TOL else "MISSED"
            print(f"{TITLE[arch]:<28s} {r['ratio']:12.3f}x {'<= ' + str(TARGET_RATIO[arch]):>8s} "
                  f"{r['max_abs_px']:16.2e}   time {v_time}, output {v_out}")
        print(f"load average at end {os.getloadavg()[0]:.2f}")
        return 1 if (args.check and failed) else 0
    finally:
        if not args.keep:
            shutil.rmtree(work, ignore_errors=True)


def main(argv: Optional[list[str]] = None) -> int:
    args = parse_args(argv)
    if args.worker:
        if not (args.arch and args.work):
            raise SystemExit("bench_released.py: error: --worker needs --arch and --work")
        worker(args)
        return 0
    try:
        return drive(args)
    except BenchError as e:
        print(f"bench_released.py: error: {e}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
