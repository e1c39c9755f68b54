"""Reference outputs of the released networks over a grid of input sizes, for the equivalence tests.

    python tools/make_equivalence_grid.py --released-ppm PPM_CLONE --released-ds DS_CLONE \
        --released-site SITE_DIR --out tests/data/equivalence_grid

For every case of ``CASES`` (clip length T, height, width, iterations N) and each released network
(``ppmstereo_official`` against cocowy1/PPMStereo @69e9e5e, ``dynamicstereo`` against
facebookresearch/dynamic_stereo @c5077aa), the released code runs from a scratch copy
(``release_runner``: SDPA for ``flash_attn``, fp32, no absolute-path weight load)
with the equivalence rule's weights (``--seed``, default 1; the single-size references use 0),
loaded by name with ``strict=True``, on the test clip of ``release_runner.make_clip`` (smooth
texture at 6 px disparity, a square at 12 px), batch 1, eval mode, ``forward(test_mode=False)``,
in one fresh process per network at ``--threads`` (default 1) threads.

Each case becomes ``OUT/<arch>__<case>.npz``:

* the input as its seed and the SHA-256 of its uint8 bytes (``clip_seed``, ``left_sha256``,
  ``right_sha256``): the test regenerates it and checks the hash;
* ``disparity_1_16``, ``disparity_1_8``: the last full-size prediction of the 1/16 and 1/8 stages,
  ``disparity_1_4`` the final one, ``confidence_1_4`` (PPMStereo) its confidence map, each
  (T, H, W), our positive sign (the release's channel 0 negated), rounded to ``QUANTUM`` (1e-4
  px: the rounding error, at most 5e-5, is far inside the 1e-3 px tolerance) and stored with
  ``release_runner.encode_reference`` (``decode_reference`` reads it; shapes in ``meta``). The
  largest case stores the final disparity and confidence only (the stages are covered by the
  smaller cases), to keep the files small;
* ``meta``: a JSON string with the case, the seeds, the release's commit, torch, threads, and
  ``released_finite``: False where the release returns NaN (PPMStereo at T = 1 divides 0 by 0 in
  its temporal encoding); then no arrays are stored, only that fact.

The script then runs our converted presets on the same inputs and prints max |ours - released|
per case (target 1e-3 px), the machine and the time each side took. ``--cases`` picks a subset,
``--networks`` one network. Requirements of the released side as for ``tools/bench_released.py``
(``pip install --no-deps --target DIR einops unfoldNd``).
"""

from __future__ import annotations

import argparse
import json
import shutil
import subprocess
import sys
import tempfile
import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any, Optional

import numpy as np
import torch

from release_runner import (
    NETWORKS,
    TITLE,
    ReleaseError,
    StagedReleases,
    add_release_arguments,
    build_released,
    clip_sha256,
    encode_reference,
    load_reference,
    make_clip,
    reference_outputs,
    released_iterations,
    released_roots,
)

ROOT = Path(__file__).resolve().parents[1]
QUANTUM = 1e-4  # px: stored outputs are rounded to this (far inside the 1e-3 px tolerance)
DISP_TOL = 1e-3


@dataclass(frozen=True)
class Case:
    """One input size. ``networks``: the releases it is run for."""

    name: str
    frames: int
    height: int
    width: int
    iters: int
    clip_seed: int = 0
    networks: tuple[str, ...] = NETWORKS
    stages: bool = True  # also store the 1/16 and 1/8 stage outputs


# Widths where a level of the 1/8 or 1/16 correlation pyramid is odd (288, 320, 960) and one where
# none is (256); heights that are not powers of two; T = 1, 2, 5, 7 (the learned time embedding
# has 5 rows and is resized); odd N (N // 2 iterations at the coarse scales).
CASES = (
    Case("t5_h96_w288_n3", 5, 96, 288, 3, clip_seed=1),
    Case("t7_h64_w320_n5", 7, 64, 320, 5, clip_seed=2),
    Case("t1_h96_w256_n3", 1, 96, 256, 3, clip_seed=3),
    # A SceneFlow frame (540 x 960) after padding. PPMStereo's read-out attends from every 1/4 pixel
    # to every 1/4 pixel of the picked frames, ~160 s a forward here at one thread, so its 960-wide
    # case is 224 rows high (1/16: 14 rows, max-pooled to 3 in the similarity: uneven bins too).
    Case("t2_h544_w960_n2", 2, 544, 960, 2, clip_seed=4, networks=("dynamicstereo",), stages=False),
    Case("t2_h224_w960_n2", 2, 224, 960, 2, clip_seed=5, networks=("ppmstereo_official",)),
)
CASE_NAMES = tuple(c.name for c in CASES)


def stage_indices(iters: int) -> dict[str, int]:
    """Index of each stage's last prediction among the ``2 * (N // 2) + N`` full-size outputs."""
    half = iters // 2
    return {"disparity_1_16": half - 1, "disparity_1_8": 2 * half - 1, "disparity_1_4": 2 * half + iters - 1}


# ---- the released side (a worker process with the staged release on its path) -------------------


def worker(arch: str, work: Path, threads: int) -> None:
    """Run every case in ``work / 'cases.json'`` through the release; save raw outputs per case."""
    torch.set_num_threads(threads)
    net = build_released(arch, work / f"{arch}_released.pth")
    for item in json.loads((work / "cases.json").read_text()):
        case = Case(**{**item, "networks": tuple(item["networks"])})
        if arch not in case.networks:
            continue
        clip = torch.load(work / f"clip_{case.name}.pt")
        t0 = time.perf_counter()
        with torch.no_grad():
            disp, conf = released_iterations(arch, net, clip["left"], clip["right"], case.iters)
        out = {"disparity": disp, "seconds": time.perf_counter() - t0}
        if conf is not None:
            out["confidence"] = conf
        torch.save(out, work / f"released_{arch}_{case.name}.pt")
        print(f"released {arch} {case.name}: {out['seconds']:.1f} s", flush=True)


# ---- the driver ----------------------------------------------------------------------------------


def _run_released(arch: str, staged: StagedReleases, work: Path, threads: int) -> None:
    cmd = [sys.executable, str(Path(__file__).resolve()), "--worker", arch, "--work", str(work),
           "--threads", str(threads)]
    proc = subprocess.run(cmd, env=staged.env(arch, tail=ROOT), cwd=str(work), capture_output=True, text=True)
    sys.stderr.write(proc.stdout)
    if proc.returncode != 0:
        tail = "\n".join(proc.stderr.strip().splitlines()[-15:])
        raise ReleaseError(f"the released {TITLE[arch]} failed (exit {proc.returncode}):\n{tail}")


def _raw_maps(case: Case, raw: dict[str, Any]) -> dict[str, torch.Tensor]:
    """The maps a case stores, from the release's raw outputs: each (T, H, W)."""
    disp = raw["disparity"]
    maps = {k: disp[i] for k, i in stage_indices(case.iters).items() if case.stages or k == "disparity_1_4"}
    if "confidence" in raw:
        maps["confidence_1_4"] = raw["confidence"][-1]
    return maps


def _reference(arch: str, case: Case, raw: dict[str, Any], meta: dict[str, Any]) -> dict[str, np.ndarray]:
    """The npz arrays of one case from the release's raw outputs."""
    disp = raw["disparity"]
    finite = bool(torch.isfinite(disp).all())
    meta = dict(meta, released_finite=finite, released_seconds=raw["seconds"])
    if not finite:
        return {"meta": np.array(json.dumps(meta))}  # the fact only (PPMStereo at T = 1)
    maps = _raw_maps(case, raw)
    meta["shapes"] = {k: list(v.shape) for k, v in maps.items()}
    arrays = {k: encode_reference(v, QUANTUM) for k, v in maps.items()}
    arrays["meta"] = np.array(json.dumps(meta))
    return arrays


def parse_args(argv: Optional[list[str]] = None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    add_release_arguments(p)
    p.add_argument("--out", default=str(ROOT / "tests" / "data" / "equivalence_grid"), help="folder for the npz files")
    p.add_argument("--cases", nargs="+", choices=CASE_NAMES, default=list(CASE_NAMES))
    p.add_argument("--seed", type=int, default=1, help="rule-weights seed")
    p.add_argument("--threads", type=int, default=1, help="torch threads on both sides")
    p.add_argument("--keep", help="keep the scratch folder at this path")
    p.add_argument("--worker", choices=NETWORKS, help=argparse.SUPPRESS)
    p.add_argument("--work", help=argparse.SUPPRESS)
    return p.parse_args(argv)


def drive(args: argparse.Namespace) -> int:
    roots = released_roots(args)
    from ppmstereo.model_loading import build_model_from_checkpoint
    from ppmstereo.convert.api import ARCHS, convert_checkpoint
    from ppmstereo.convert.rule_weights import save_rule_checkpoint
    from ppmstereo.machine import machine_summary, matmul_rate

    cases = [c for c in CASES if c.name in args.cases]
    out_dir = Path(args.out)
    out_dir.mkdir(parents=True, exist_ok=True)
    work = Path(args.keep).resolve() if args.keep else Path(tempfile.mkdtemp(prefix="equivalence_grid_"))
    work.mkdir(parents=True, exist_ok=True)
    torch.set_num_threads(args.threads)
    print(f"machine: {machine_summary(matmul_rate())}")
    try:
        staged = StagedReleases(work, roots, args.released_site)
        (work / "cases.json").write_text(json.dumps([asdict(c) for c in cases]))
        for case in cases:
            left, right = make_clip(case.frames, case.height, case.width, seed=case.clip_seed)
            torch.save({"left": left, "right": right}, work / f"clip_{case.name}.pt")
        worst = 0.0
        for arch in args.networks:
            src = save_rule_checkpoint(ARCHS[arch].load_manifest(), work / f"{arch}_released.pth", seed=args.seed)
            convert_checkpoint(arch, src, work / f"{arch}_ours.pt")
            _run_released(arch, staged, work, args.threads)
            model, _ = build_model_from_checkpoint(work / f"{arch}_ours.pt")
            model.eval()
            for case in cases:
                if arch not in case.networks:
                    continue
                clip = torch.load(work / f"clip_{case.name}.pt")
                meta = dict(asdict(case), arch=arch, weight_seed=args.seed, quantum=QUANTUM,
                            left_sha256=clip_sha256(clip["left"]), right_sha256=clip_sha256(clip["right"]),
                            released_commit=staged.commits[arch], torch=torch.__version__, threads=args.threads)
                path = out_dir / f"{arch}__{case.name}.npz"
                raw = torch.load(work / f"released_{arch}_{case.name}.pt")
                np.savez(path, **_reference(arch, case, raw, meta))
                meta, stored = load_reference(path)
                t0 = time.perf_counter()
                ours = reference_outputs(model, clip["left"], clip["right"], case.iters)
                secs = time.perf_counter() - t0
                if not meta["released_finite"]:
                    print(f"{arch:<19s} {case.name:<17s} released output not finite; ours finite: "
                          f"{bool(torch.isfinite(ours['disparity_1_4']).all())}")
                    continue
                exact = _raw_maps(case, raw)  # the release's unrounded outputs
                diffs = {k: float((ours[k] - exact[k]).abs().max()) for k in stored}
                to_stored = max(float(np.abs(ours[k].numpy() - v).max()) for k, v in stored.items())
                worst = max(worst, to_stored)
                shown = ", ".join(f"{k.replace('disparity_', '')} {v:.2e}" for k, v in diffs.items())
                print(f"{arch:<19s} {case.name:<17s} max |ours - released| {shown} (to the stored, rounded "
                      f"file: {to_stored:.2e}); released {meta['released_seconds']:.1f} s, ours {secs:.1f} s")
        print(f"worst difference to the stored files {worst:.2e} (target {DISP_TOL:g}); files in {out_dir}")
        return 0 if worst <= DISP_TOL else 1
    finally:
        if not args.keep:
            shutil.rmtree(work, ignore_errors=True)


def main(argv: Optional[list[str]] = None) -> int:
    args = parse_args(argv)
    if args.worker:
        if not args.work:
            raise SystemExit("make_equivalence_grid.py: error: --worker needs --work")
        worker(args.worker, Path(args.work), args.threads)
        return 0
    try:
        return drive(args)
    except ReleaseError as e:
        print(f"make_equivalence_grid.py: error: {e}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
