"""Speed, side by side: our released-network presets against the released code, on one input.

    python scripts/bench_released.py --released-ppm PPM_CLONE --released-ds DS_CLONE \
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
or into, this repository), with the changes it needs on a CPU and no others:
- ``flash_attn_func`` (PPMStereo's memory read-out) is a stand-in module that calls PyTorch's
  ``scaled_dot_product_attention`` with the same softmax scale, transposing the flash-attn
  layout (B, L, H, D) around the call;
- the ``.to(dtype=torch.bfloat16)`` casts of q, k, v around that call are removed (fp32
  throughout, as in the equivalence references);
- the ConvNeXt ``Feature`` module's load of its pretrained weights from an absolute path in
  ``__init__`` is skipped (the rule-made checkpoint carries those tensors too).

Of ``timm`` the release uses ``trunc_normal_`` (at construction, overwritten by the load) and
``DropPath`` (the identity in eval mode). The real timm is used when it imports on the released
side; otherwise (timm needs a working torchvision) a stand-in with those two names goes first on
that side's path, and the report's first lines say which.

Requirements of the released side only (they are not dependencies of ppmstereo; keep them out of
the main environment): ``einops`` (both releases) and ``unfoldNd`` (PPMStereo), optionally
``timm``. For example::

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
import importlib.util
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

ROOT = Path(__file__).resolve().parents[1]

NETWORKS = ("ppmstereo_official", "dynamicstereo")
TARGET_RATIO = {"ppmstereo_official": 0.75, "dynamicstereo": 0.85}
DISP_TOL = 1e-3  # px, max abs
TITLE = {"ppmstereo_official": "PPMStereo (official preset)", "dynamicstereo": "DynamicStereo"}

# What each release is, where its network class lives, and how its checkpoints were built.
RELEASED = {
    "ppmstereo_official": {
        "option": "--released-ppm",
        "env": "PPMSTEREO_RELEASED_PPM",
        "what": "a clone of cocowy1/PPMStereo (commit 69e9e5e)",
        "commit": "69e9e5e",
        "marker": "models/core/ppmstereo.py",
        "package": None,  # imported as models.core.ppmstereo from the copy's root
        "module": "models.core.ppmstereo",
        "cls": "PPMStereo",
        "kwargs": dict(num_frames=5, attention_type="self_stereo_temporal_update_time_update_space",
                       use_3d_update_block=True, different_update_blocks=True, use_convex_3d=True),
        "needs": ("einops", "unfoldNd"),
    },
    "dynamicstereo": {
        "option": "--released-ds",
        "env": "PPMSTEREO_RELEASED_DS",
        "what": "a clone of facebookresearch/dynamic_stereo (commit c5077aa)",
        "commit": "c5077aa",
        "marker": "models/core/dynamic_stereo.py",
        "package": "dynamic_stereo",  # its modules import dynamic_stereo.models.core....
        "module": "dynamic_stereo.models.core.dynamic_stereo",
        "cls": "DynamicStereo",
        "kwargs": dict(num_frames=5, attention_type="self_stereo_temporal_update_time_update_space",
                       use_3d_update_block=True, different_update_blocks=True),
        "needs": ("einops",),
    },
}

# The CPU changes to the scratch copy of PPMStereo: (file, text, replacement, expected count).
PPM_PATCHES = (
    ("models/core/ppmstereo.py", ".to(dtype=torch.bfloat16)", "", 6),
    ("models/core/convnext.py", 'self.convnext.load_state_dict(torch.load(model_path)["model"], strict=True)',
     "pass  # bench_released.py: pretrained load skipped, the checkpoint carries these tensors", 1),
)

FLASH_SHIM = '''"""Stand-in for flash_attn on a CPU (written by ppmstereo's scripts/bench_released.py)."""
import torch.nn.functional as F


def flash_attn_func(q, k, v, dropout_p=0.0, softmax_scale=None, causal=False, **kwargs):
    """flash-attn layout (B, L, H, D) in and out; PyTorch's SDPA in between, same scale."""
    if dropout_p or causal or kwargs:
        raise NotImplementedError("bench stand-in: only dropout_p=0, causal=False")
    out = F.scaled_dot_product_attention(q.transpose(1, 2), k.transpose(1, 2), v.transpose(1, 2),
                                         scale=softmax_scale)
    return out.transpose(1, 2)


def flash_attn_qkvpacked_func(*args, **kwargs):
    raise NotImplementedError("bench stand-in: flash_attn_qkvpacked_func is not used by PPMStereo")
'''

TIMM_SHIM = '''"""Stand-in for timm.models.layers (written by ppmstereo's scripts/bench_released.py)."""
import torch
from torch import nn


def trunc_normal_(tensor, mean=0.0, std=1.0, a=-2.0, b=2.0):
    return nn.init.trunc_normal_(tensor, mean=mean, std=std, a=a, b=b)


class DropPath(nn.Module):
    """Stochastic depth per sample; the identity in eval mode or with drop_prob 0 (as timm's)."""

    def __init__(self, drop_prob=0.0, scale_by_keep=True):
        super().__init__()
        self.drop_prob, self.scale_by_keep = drop_prob, scale_by_keep

    def forward(self, x):
        if self.drop_prob == 0.0 or not self.training:
            return x
        keep = 1.0 - self.drop_prob
        mask = x.new_empty((x.shape[0],) + (1,) * (x.ndim - 1)).bernoulli_(keep)
        return x * (mask / keep if self.scale_by_keep else mask)
'''


class BenchError(RuntimeError):
    """A one-line, user-facing error."""


# ---- the input clip ------------------------------------------------------------------------------


def _smooth_texture(gen: torch.Generator, h: int, w: int) -> torch.Tensor:
    """(3, h, w) float in [0, 255]: band-limited colour noise, cells of 4 to 32 px."""
    out = torch.zeros(1, 3, h, w)
    amp = 1.0
    for cell in (4, 8, 16, 32):
        grid = torch.rand(1, 3, h // cell + 3, w // cell + 3, generator=gen) * 2 - 1
        up = torch.nn.functional.interpolate(grid, scale_factor=cell, mode="bicubic", align_corners=False)
        out += amp * up[:, :, :h, :w]
        amp *= 0.7
    out = (out - out.mean()) / out.std()
    return (128 + 45 * out[0]).clamp(0, 255)


def _paste(img: torch.Tensor, tex: torch.Tensor, x: int, y: int) -> None:
    """Paste ``tex`` (3, s, s) into ``img`` (3, H, W) at column ``x``, row ``y``, clipped."""
    h, w = img.shape[1:]
    s_h, s_w = tex.shape[1:]
    x0, x1, y0, y1 = max(x, 0), min(x + s_w, w), max(y, 0), min(y + s_h, h)
    if x0 < x1 and y0 < y1:
        img[:, y0:y1, x0:x1] = tex[:, y0 - y:y1 - y, x0 - x:x1 - x]


def make_clip(frames: int, height: int, width: int, seed: int = 0) -> tuple[torch.Tensor, torch.Tensor]:
    """The benchmark's stereo video: (1, T, 3, H, W) left and right, uint8 values as float.

    Background: a smooth texture panning 2 px per frame at disparity 6 px. A textured square
    (side H/4) at disparity 12 px moves 3 px per frame to the right. Integer shifts, so the
    right view is exact: right pixel x' sees the left pixel x' + d.
    """
    gen = torch.Generator().manual_seed(seed)
    pan, d_bg, d_sq, step = 2, 6, 12, 3
    bg = _smooth_texture(gen, height, width + pan * frames + d_bg + 1)
    side = max(height // 4, 4)
    sq = _smooth_texture(gen, side, side)
    left, right = [], []
    for t in range(frames):
        p = pan * t
        lt, rt = bg[:, :, p:p + width].clone(), bg[:, :, p + d_bg:p + d_bg + width].clone()
        xs, ys = width // 3 + step * t, (height - side) // 2
        _paste(lt, sq, xs, ys)
        _paste(rt, sq, xs - d_sq, ys)
        left.append(lt)
        right.append(rt)
    as_uint8 = lambda v: torch.stack(v).round().clamp(0, 255).to(torch.uint8).float()[None]  # noqa: E731
    return as_uint8(left), as_uint8(right)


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


def matmul_rate(n: int = 2048, repeats: int = 5) -> float:
    """Best-of-``repeats`` GMAC/s of an n x n fp32 matmul (after one warm-up)."""
    a, b = torch.randn(n, n), torch.randn(n, n)
    best = float("inf")
    for _ in range(repeats + 1):
        t0 = time.perf_counter()
        a @ b
        best = min(best, time.perf_counter() - t0)
    return n**3 / best / 1e9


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
    from ppmstereo.checkpoint import build_model_from_checkpoint

    model, _ = build_model_from_checkpoint(work / f"{arch}_ours.pt")
    model.eval()
    return model, lambda left, right: model(left, right, iters=iters).disparity


def _released(arch: str, work: Path, iters: int) -> tuple[torch.nn.Module, Forward]:
    spec = RELEASED[arch]
    import importlib

    module = importlib.import_module(spec["module"])
    net = getattr(module, spec["cls"])(**spec["kwargs"])
    state = torch.load(work / f"{arch}_released.pth", map_location="cpu")["model"]
    net.load_state_dict(state, strict=True)  # every tensor by name, nothing removed
    net.eval()

    if arch == "ppmstereo_official":  # test_mode returns (final prediction (B, T, 1, H, W), uncertainty)
        return net, lambda left, right: -net(left, right, iters=iters, test_mode=True)[0]
    # DynamicStereo's test_mode returns the final prediction as (T, B, 1, H, W)
    return net, lambda left, right: -net(left, right, iters=iters, test_mode=True).transpose(0, 1)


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


def _released_root(arch: str, given: Optional[str]) -> Path:
    spec = RELEASED[arch]
    path = given or os.environ.get(spec["env"])
    if not path:
        raise BenchError(f"the released {TITLE[arch]} code is needed: pass {spec['option']} PATH or set "
                         f"{spec['env']} ({spec['what']})")
    root = Path(path).expanduser().resolve()
    if not (root / spec["marker"]).is_file():
        raise BenchError(f"{spec['option']} {path}: no {spec['marker']} there; expected {spec['what']}")
    return root


def _git_commit(root: Path) -> str:
    try:
        out = subprocess.run(["git", "-C", str(root), "rev-parse", "--short=7", "HEAD"], capture_output=True,
                             text=True, timeout=20)
    except (OSError, subprocess.TimeoutExpired):
        return "unknown"
    return out.stdout.strip() if out.returncode == 0 else "unknown"


def _find(name: str, paths: list[str]) -> bool:
    """Is ``name`` importable from ``paths`` + this interpreter's path, without importing it?"""
    saved = list(sys.path)
    try:
        sys.path[:0] = paths
        return importlib.util.find_spec(name) is not None
    finally:
        sys.path[:] = saved


def _timm_works(paths: list[str]) -> bool:
    """Does ``timm.models.layers`` import on the released side (it needs a working torchvision)?"""
    if not _find("timm", paths):
        return False
    env = dict(os.environ, PYTHONPATH=os.pathsep.join(paths))
    try:
        proc = subprocess.run([sys.executable, "-c", "import timm.models.layers"], env=env, capture_output=True,
                              timeout=120)
    except subprocess.TimeoutExpired:
        return False
    return proc.returncode == 0


def stage_released(arch: str, root: Path, dest: Path) -> Path:
    """Copy the release's ``models/`` Python files under ``dest`` and apply the CPU changes.

    Returns the folder to put on ``sys.path`` for its imports.
    """
    spec = RELEASED[arch]
    top = dest / arch
    pkg = top / spec["package"] if spec["package"] else top
    for src in sorted((root / "models").rglob("*.py")):
        out = pkg / "models" / src.relative_to(root / "models")
        out.parent.mkdir(parents=True, exist_ok=True)
        shutil.copyfile(src, out)
    if arch == "ppmstereo_official":
        for rel, old, new, count in PPM_PATCHES:
            path = pkg / rel
            text = path.read_text()
            if text.count(old) != count:
                raise BenchError(f"{root / rel}: expected {count}x {old!r}, found {text.count(old)}; is this "
                                 f"{spec['what']}?")
            path.write_text(text.replace(old, new))
    return top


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
    p.add_argument("--released-ppm", help="clone of cocowy1/PPMStereo (or env PPMSTEREO_RELEASED_PPM)")
    p.add_argument("--released-ds", help="clone of facebookresearch/dynamic_stereo (or env PPMSTEREO_RELEASED_DS)")
    p.add_argument("--released-site", help="extra import path for the released processes only, holding einops, "
                   "unfoldNd (and optionally timm); or env PPMSTEREO_RELEASED_SITE")
    p.add_argument("--networks", nargs="+", choices=NETWORKS, default=list(NETWORKS))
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
    roots = {arch: _released_root(arch, args.released_ppm if arch == "ppmstereo_official" else args.released_ds)
             for arch in args.networks}
    site = args.released_site or os.environ.get("PPMSTEREO_RELEASED_SITE")
    extra = [str(Path(site).expanduser().resolve())] if site else []
    if site and not Path(extra[0]).is_dir():
        raise BenchError(f"--released-site {site}: not a folder")
    for arch in args.networks:
        missing = [m for m in RELEASED[arch]["needs"] if not _find(m, extra)]
        if missing:
            raise BenchError(f"the released {TITLE[arch]} code needs {', '.join(missing)}, which ppmstereo does not: "
                             f"pip install --target DIR {' '.join(missing)} and pass --released-site DIR")
    real_timm = "ppmstereo_official" in args.networks and _timm_works(extra)

    from ppmstereo.convert.api import ARCHS, convert_checkpoint
    from ppmstereo.convert.rule_weights import save_rule_checkpoint

    work = Path(args.keep).resolve() if args.keep else Path(tempfile.mkdtemp(prefix="bench_released_"))
    work.mkdir(parents=True, exist_ok=True)
    try:
        t_setup = time.perf_counter()
        left, right = make_clip(args.frames, args.height, args.width)
        torch.save({"left": left, "right": right}, work / "clip.pt")
        released_dir = work / "released"
        shims = released_dir / "shims"
        (shims / "flash_attn").mkdir(parents=True, exist_ok=True)
        (shims / "flash_attn" / "__init__.py").write_text(FLASH_SHIM)
        if not real_timm:
            (shims / "timm" / "models" / "layers").mkdir(parents=True, exist_ok=True)
            (shims / "timm" / "__init__.py").write_text(
                '"""Stand-in for timm (bench_released.py)."""\nfrom timm import models  # noqa: F401\n\n\n'
                "def create_model(*args, **kwargs):\n    raise RuntimeError('bench stand-in: timm.create_model')\n")
            (shims / "timm" / "models" / "__init__.py").write_text("from timm.models import layers  # noqa: F401\n")
            (shims / "timm" / "models" / "layers" / "__init__.py").write_text(TIMM_SHIM)
        paths = {}
        for arch in args.networks:
            paths[arch] = stage_released(arch, roots[arch], released_dir)
            src = save_rule_checkpoint(ARCHS[arch].load_manifest(), work / f"{arch}_released.pth", seed=args.seed)
            convert_checkpoint(arch, src, work / f"{arch}_ours.pt")
        setup_s = time.perf_counter() - t_setup

        base_env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
        py_ours = os.pathsep.join([str(ROOT)] + ([os.environ["PYTHONPATH"]] if os.environ.get("PYTHONPATH") else []))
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
        envs = {"ours": dict(base_env, PYTHONPATH=py_ours)}
        for arch in args.networks:
            envs["released"] = dict(base_env, PYTHONPATH=os.pathsep.join([str(shims), *extra, str(paths[arch])]))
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
                             "max_abs_px": diff, "released_commit": _git_commit(roots[arch])}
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
