"""Running the released networks from a scratch copy, for side-by-side checks of our port.

Used by ``tools/bench_released.py`` (speed) and ``tools/make_equivalence_grid.py`` (the
reference outputs that ``tests/test_equivalence_grid.py`` compares against). Nothing here is
imported by the model, training or evaluation code, and nothing of the releases ships with
ppmstereo: the user passes paths to two clones,

* cocowy1/PPMStereo @69e9e5e (``--released-ppm`` or ``PPMSTEREO_RELEASED_PPM``),
* facebookresearch/dynamic_stereo @c5077aa (``--released-ds`` or ``PPMSTEREO_RELEASED_DS``),

and the Python files of their ``models/`` folders are copied into a temporary folder, where the
changes a CPU needs, and no others, are applied:

* ``flash_attn_func`` (PPMStereo's memory read-out) becomes a stand-in that calls PyTorch's
  ``scaled_dot_product_attention`` with the same softmax scale, transposing the flash-attn
  layout (B, L, H, D) around the call;
* the ``.to(dtype=torch.bfloat16)`` casts of q, k, v around that call are removed (fp32 throughout);
* the ConvNeXt ``Feature`` module's load of pretrained weights from an absolute path in its
  ``__init__`` is skipped (a rule-made checkpoint carries those tensors too).

Of ``timm`` the release uses ``trunc_normal_`` (at construction, overwritten by the load) and
``DropPath`` (the identity in eval mode): the real timm is used where it imports, else a stand-in
with those two names. The releases also need ``einops`` (both) and ``unfoldNd`` (PPMStereo), which
are not ppmstereo dependencies: install them into a separate folder (``pip install --target DIR
einops unfoldNd``) and pass it as ``--released-site`` (``PPMSTEREO_RELEASED_SITE``); it goes on the
path of the released processes only.
"""

from __future__ import annotations

import argparse
import hashlib
import importlib
import importlib.util
import json
import lzma
import os
import shutil
import subprocess
import sys
from pathlib import Path
from typing import Any, Callable, Optional, Sequence

import numpy as np
import torch

from ppmstereo.spec import catalog

# How to run each release whose code this runner knows: where its clone is given, where its
# network class lives, and how its checkpoints were built (the architecture itself, its label,
# manifest and preset, is the catalog's entry, ppmstereo/spec/builtins.py).
RELEASED: dict[str, dict[str, Any]] = {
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

#: the catalog's released architectures that this runner can run, and their titles
NETWORKS = tuple(name for name in catalog.names("arch") if name in RELEASED)
TITLE = {name: catalog.lookup("arch", name).info.title for name in NETWORKS}

# The CPU changes to the scratch copy of PPMStereo: (file, text, replacement, expected count).
PPM_PATCHES = (
    ("models/core/ppmstereo.py", ".to(dtype=torch.bfloat16)", "", 6),
    ("models/core/convnext.py", 'self.convnext.load_state_dict(torch.load(model_path)["model"], strict=True)',
     "pass  # ppmstereo release_runner: pretrained load skipped, the checkpoint carries these tensors", 1),
)

FLASH_SHIM = '''"""Stand-in for flash_attn on a CPU (written by release_runner)."""
import torch.nn.functional as F


def flash_attn_func(q, k, v, dropout_p=0.0, softmax_scale=None, causal=False, **kwargs):
    """flash-attn layout (B, L, H, D) in and out; PyTorch's SDPA in between, same scale."""
    if dropout_p or causal or kwargs:
        raise NotImplementedError("stand-in: only dropout_p=0, causal=False")
    out = F.scaled_dot_product_attention(q.transpose(1, 2), k.transpose(1, 2), v.transpose(1, 2),
                                         scale=softmax_scale)
    return out.transpose(1, 2)


def flash_attn_qkvpacked_func(*args, **kwargs):
    raise NotImplementedError("stand-in: flash_attn_qkvpacked_func is not used by PPMStereo")
'''

TIMM_SHIM = '''"""Stand-in for timm.models.layers (written by release_runner)."""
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

TIMM_INIT = ('"""Stand-in for timm (release_runner)."""\nfrom timm import models  # noqa: F401\n\n\n'
             "def create_model(*args, **kwargs):\n    raise RuntimeError('stand-in: timm.create_model')\n")


class ReleaseError(RuntimeError):
    """A one-line, user-facing error about the released code or its environment."""


def released_root(arch: str, given: Optional[str]) -> Path:
    """The clone of ``arch``'s release: ``given`` or the environment variable, checked."""
    spec = RELEASED[arch]
    path = given or os.environ.get(spec["env"])
    if not path:
        raise ReleaseError(f"the released {TITLE[arch]} code is needed: pass {spec['option']} PATH or set "
                           f"{spec['env']} ({spec['what']})")
    root = Path(path).expanduser().resolve()
    if not (root / spec["marker"]).is_file():
        raise ReleaseError(f"{spec['option']} {path}: no {spec['marker']} there; expected {spec['what']}")
    return root


def add_release_arguments(parser: argparse.ArgumentParser) -> None:
    """``--released-ppm``, ``--released-ds``, ``--released-site`` and ``--networks``: where the
    releases and their extra packages are, and which networks to run."""
    parser.add_argument("--released-ppm", help="clone of cocowy1/PPMStereo (or env PPMSTEREO_RELEASED_PPM)")
    parser.add_argument("--released-ds", help="clone of facebookresearch/dynamic_stereo (or env PPMSTEREO_RELEASED_DS)")
    parser.add_argument("--released-site", help="extra import path for the released processes only, holding einops, "
                        "unfoldNd (and optionally timm); or env PPMSTEREO_RELEASED_SITE")
    parser.add_argument("--networks", nargs="+", choices=NETWORKS, default=list(NETWORKS))


def released_roots(args: argparse.Namespace) -> dict[str, Path]:
    """The checked clone of each network in ``args.networks`` (see :func:`add_release_arguments`)."""
    given = {"ppmstereo_official": args.released_ppm, "dynamicstereo": args.released_ds}
    return {arch: released_root(arch, given[arch]) for arch in args.networks}


def git_commit(root: Path) -> str:
    """Short commit of the clone at ``root``, or ``unknown``."""
    try:
        out = subprocess.run(["git", "-C", str(root), "rev-parse", "--short=7", "HEAD"], capture_output=True,
                             text=True, timeout=20)
    except (OSError, subprocess.TimeoutExpired):
        return "unknown"
    return out.stdout.strip() if out.returncode == 0 else "unknown"


def find_module(name: str, paths: list[str]) -> bool:
    """Is ``name`` importable from ``paths`` + this interpreter's path, without importing it?"""
    saved = list(sys.path)
    try:
        sys.path[:0] = paths
        return importlib.util.find_spec(name) is not None
    finally:
        sys.path[:] = saved


def timm_works(paths: list[str]) -> bool:
    """Does ``timm.models.layers`` import on the released side (it needs a working torchvision)?"""
    if not find_module("timm", paths):
        return False
    env = dict(os.environ, PYTHONPATH=os.pathsep.join(paths))
    try:
        proc = subprocess.run([sys.executable, "-c", "import timm.models.layers"], env=env, capture_output=True,
                              timeout=120)
    except subprocess.TimeoutExpired:
        return False
    return proc.returncode == 0


def site_paths(site: Optional[str], networks: list[str]) -> list[str]:
    """The released side's extra import folder (``--released-site``), checked for what it must hold."""
    site = site or os.environ.get("PPMSTEREO_RELEASED_SITE")
    extra = [str(Path(site).expanduser().resolve())] if site else []
    if site and not Path(extra[0]).is_dir():
        raise ReleaseError(f"--released-site {site}: not a folder")
    for arch in networks:
        missing = [m for m in RELEASED[arch]["needs"] if not find_module(m, extra)]
        if missing:
            raise ReleaseError(f"the released {TITLE[arch]} code needs {', '.join(missing)}, which ppmstereo does "
                               f"not: pip install --target DIR {' '.join(missing)} and pass --released-site DIR")
    return extra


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
                raise ReleaseError(f"{root / rel}: expected {count}x {old!r}, found {text.count(old)}; is this "
                                   f"{spec['what']}?")
            path.write_text(text.replace(old, new))
    return top


def write_shims(dest: Path, real_timm: bool) -> Path:
    """Write the flash_attn (and, without a working timm, the timm) stand-ins; return their folder."""
    shims = dest / "shims"
    (shims / "flash_attn").mkdir(parents=True, exist_ok=True)
    (shims / "flash_attn" / "__init__.py").write_text(FLASH_SHIM)
    if not real_timm:
        (shims / "timm" / "models" / "layers").mkdir(parents=True, exist_ok=True)
        (shims / "timm" / "__init__.py").write_text(TIMM_INIT)
        (shims / "timm" / "models" / "__init__.py").write_text("from timm.models import layers  # noqa: F401\n")
        (shims / "timm" / "models" / "layers" / "__init__.py").write_text(TIMM_SHIM)
    return shims


class StagedReleases:
    """Scratch copies of the releases under ``work / "released"``, with the environments that run them.

    ``env(arch)`` is the environment of a process that imports the staged release of ``arch``
    (shims, ``--released-site``, the copy; never this repository); ``ours_env()`` that of a
    process that imports ppmstereo.
    """

    def __init__(self, work: Path, roots: dict[str, Path], site: Optional[str]) -> None:
        networks = list(roots)
        self.extra = site_paths(site, networks)
        self.real_timm = "ppmstereo_official" in networks and timm_works(self.extra)
        dest = work / "released"
        self.shims = write_shims(dest, self.real_timm)
        self.paths = {arch: stage_released(arch, root, dest) for arch, root in roots.items()}
        self.commits = {arch: git_commit(root) for arch, root in roots.items()}
        self._base = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}

    def env(self, arch: str, tail: Optional[Path] = None) -> dict[str, str]:
        """``tail``: a folder searched last (e.g. this repository, for a worker script's own imports)."""
        paths = [str(self.shims), *self.extra, str(self.paths[arch])] + ([str(tail)] if tail else [])
        return dict(self._base, PYTHONPATH=os.pathsep.join(paths))

    def ours_env(self, repo_root: Path) -> dict[str, str]:
        outer = [os.environ["PYTHONPATH"]] if os.environ.get("PYTHONPATH") else []
        return dict(self._base, PYTHONPATH=os.pathsep.join([str(repo_root), *outer]))


def build_released(arch: str, checkpoint: Path) -> torch.nn.Module:
    """The released network of ``arch`` (importable only in a process with ``StagedReleases.env``),
    built with its checkpoints' constructor arguments, loaded from ``checkpoint`` with
    ``strict=True`` (every tensor by name, nothing removed), in eval mode."""
    spec = RELEASED[arch]
    module = importlib.import_module(spec["module"])
    net = getattr(module, spec["cls"])(**spec["kwargs"])
    state = torch.load(checkpoint, map_location="cpu")["model"]
    net.load_state_dict(state, strict=True)
    return net.eval()


def released_final(arch: str, net: torch.nn.Module, iters: int) -> Callable[[torch.Tensor, torch.Tensor], torch.Tensor]:
    """(left, right) (B, T, 3, H, W) -> the release's final disparity (B, T, 1, H, W), our sign."""
    if arch == "ppmstereo_official":  # test_mode returns (final flow (B, T, 1, H, W), uncertainty)
        return lambda left, right: -net(left, right, iters=iters, test_mode=True)[0]
    # DynamicStereo's test_mode returns the final flow as (T, B, 1, H, W)
    return lambda left, right: -net(left, right, iters=iters, test_mode=True).transpose(0, 1)


def released_iterations(arch: str, net: torch.nn.Module, left: torch.Tensor, right: torch.Tensor,
                        iters: int) -> tuple[torch.Tensor, Optional[torch.Tensor]]:
    """Every iteration's full-size output of the release for one clip (batch 1).

    Returns ``(disparity, confidence)``: ``(P, T, H, W)`` in our positive convention (the release's
    channel 0 negated), ``P = 2 * (iters // 2) + iters`` predictions (1/16, 1/8, then 1/4 stage),
    and PPMStereo's ``(P, T, H, W)`` confidence maps (None for DynamicStereo).
    """
    out = net(left, right, iters=iters, test_mode=False)
    if arch == "ppmstereo_official":  # (predictions, uncertainties), each (P, B, T, C, H, W)
        preds, conf = out
        return -preds[:, 0, :, 0], conf[:, 0, :, 0]
    return -out[:, :, 0, 0], None  # DynamicStereo: (P, T, B, C, H, W)


def clip_sha256(x: torch.Tensor) -> str:
    """SHA-256 of a clip's uint8 bytes (x: uint8 values as float, as :func:`make_clip` returns)."""
    return hashlib.sha256(x.to(torch.uint8).contiguous().numpy().tobytes()).hexdigest()


def encode_reference(x: torch.Tensor, quantum: float) -> np.ndarray:
    """A float map, rounded to multiples of ``quantum``, as compact bytes (uint8 array).

    The integers ``round(x / quantum)`` are differenced along the last axis (neighbouring outputs
    are close, so the differences are small) and LZMA-compressed: about 1 byte a value at
    ``quantum = 1e-4`` for the released networks' outputs, a third of float32 with zip.
    """
    q = np.round(x.double().numpy() / quantum)
    if np.abs(q).max(initial=0) >= 2**31:
        raise ValueError(f"values up to {float(x.abs().max()):.3g} do not fit int32 at quantum {quantum:g}")
    d = np.diff(q.astype(np.int64), axis=-1, prepend=0).astype("<i4")
    return np.frombuffer(lzma.compress(d.tobytes(), preset=9), dtype=np.uint8)


def decode_reference(blob: np.ndarray, shape: Sequence[int], quantum: float) -> np.ndarray:
    """Inverse of :func:`encode_reference`: the rounded values as float32 of ``shape``."""
    d = np.frombuffer(lzma.decompress(np.asarray(blob, dtype=np.uint8).tobytes()), dtype="<i4")
    return (np.cumsum(d.reshape(tuple(shape)).astype(np.int64), axis=-1) * quantum).astype(np.float32)


def load_reference(path: Path) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
    """(meta, decoded maps) of one reference case written by ``tools/make_equivalence_grid.py``:
    an npz of a JSON ``meta`` string (with ``quantum`` and the ``shapes`` of the maps) and one
    :func:`encode_reference` array per map."""
    with np.load(path) as z:
        meta = json.loads(str(z["meta"]))
        maps = {k: decode_reference(z[k], shape, meta["quantum"]) for k, shape in meta.get("shapes", {}).items()}
    return meta, maps


def reference_outputs(model: torch.nn.Module, left: torch.Tensor, right: torch.Tensor,
                      iters: int) -> dict[str, torch.Tensor]:
    """Our model's outputs under a reference case's keys, each (T, H, W) (batch 1, no grad):
    ``disparity_1_16``, ``disparity_1_8`` (the stages' last predictions, full size),
    ``disparity_1_4`` (final) and, where the model has a confidence head, ``confidence_1_4``."""
    with torch.no_grad():
        pred = model(left, right, iters=iters, return_stages=True)
    out = {"disparity_1_16": pred.stages["1/16"], "disparity_1_8": pred.stages["1/8"], "disparity_1_4": pred.disparity}
    if pred.confidence is not None:
        out["confidence_1_4"] = pred.confidence
    return {k: v[0, :, 0] for k, v in out.items()}


def smooth_texture(gen: torch.Generator, h: int, w: int) -> torch.Tensor:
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
    """A test stereo video: (1, T, 3, H, W) left and right, uint8 values as float.

    Background: a smooth texture panning 2 px per frame at disparity 6 px. A textured square
    (side H/4) at disparity 12 px moves 3 px per frame to the right. Integer shifts, so the
    right view is exact: right pixel x' sees the left pixel x' + d.
    """
    gen = torch.Generator().manual_seed(seed)
    pan, d_bg, d_sq, step = 2, 6, 12, 3
    bg = smooth_texture(gen, height, width + pan * frames + d_bg + 1)
    side = max(height // 4, 4)
    sq = smooth_texture(gen, side, side)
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


__all__ = [
    "NETWORKS", "RELEASED", "ReleaseError", "StagedReleases", "TITLE", "add_release_arguments", "build_released",
    "clip_sha256", "released_roots",
    "decode_reference", "encode_reference", "git_commit", "load_reference", "make_clip", "reference_outputs",
    "released_final", "released_iterations", "released_root", "stage_released",
]
