"""Start-up cost of the Dynamic Replica training set at full size (docs/benchmarks.md).

    python tools/measure_dr_startup.py --root /tmp/dr_full --sequences 484 --frames 300

Builds, once, a fake ``<root>/train`` of the real split's size (DynamicStereo's train split:
484 sequences of 300 stereo frames, 290 400 annotations): an index whose annotations carry every
field the real ones do (viewpoint, depth, mask, flows, trajectories, meta) with full-precision
floats, and empty image and depth files (the start-up only looks at the index and the file
tree; no image is decoded). Then constructs ``DynamicReplica(root, "train", sample_len=5)`` in
fresh processes, each reporting its wall time, peak RSS (``ru_maxrss``), RSS after the build
and the dataset's own size by ``tracemalloc``: ``--runs`` times (the first after removing any
cached index, so it is the cold start; the others are requeues).
"""

from __future__ import annotations

import argparse
import gzip
import json
import os
import subprocess
import sys
import time
from pathlib import Path
from typing import Optional

ROOT = Path(__file__).resolve().parents[1]


def annotation(seq: str, cam: str, t: int, pose: tuple, rng) -> dict:
    """One annotation with the real index's fields and float precision; ``pose`` = (R, T) of the
    left camera (the right one is 5 cm to its right, as in a rectified rig)."""
    d = f"{seq}_source_{cam}"
    rot, trans = pose
    shift = 0.05 if cam == "right" else 0.0
    return {
        "sequence_name": seq, "camera_name": cam, "frame_number": t, "frame_timestamp": t / 30.0,
        "image": {"path": f"{d}/images/{d}-{t:04d}.png", "size": [720, 1280]},
        "depth": {"path": f"{d}/depths/{d}_{t:04d}.geometric.png", "scale_adjustment": 1.0, "mask_path": None},
        "mask": {"path": f"{d}/masks/{d}-{t:04d}.png", "mass": float(rng.uniform(1e4, 1e5))},
        "viewpoint": {"R": rot, "T": [trans[0] + shift, trans[1], trans[2]],
                      "focal_length": [1.8712403774261475, 1.8712403774261475],
                      "principal_point": [0.0, 0.0], "intrinsics_format": "ndc_isotropic"},
        "camera_quality_score": None, "point_cloud": None,
        "flow_forward": {"path": f"{d}/flow_forward/flow_forward_{t:04d}.png"},
        "flow_forward_mask": {"path": f"{d}/flow_forward/flow_forward_mask_{t:04d}.png"},
        "flow_backward": {"path": f"{d}/flow_backward/flow_backward_{t:04d}.png"},
        "flow_backward_mask": {"path": f"{d}/flow_backward/flow_backward_mask_{t:04d}.png"},
        "trajectories": {"path": f"{d}/trajectories/{t:06d}.pth"},
        "instance_id_map_path": f"{d}/instance_id_maps/{d}-{t:04d}.pkl",
        "meta": {"source": "dynamic_replica_fake", "camera": cam},
    }


def build_tree(root: Path, sequences: int, frames: int) -> int:
    """Write ``<root>/train`` (index and empty files); returns the number of annotations.
    The index lists each sequence's left frames, then its right frames, as the real one does."""
    import numpy as np

    rng = np.random.default_rng(0)
    split = root / "train"
    anns = []
    for s in range(sequences):
        seq = f"{s:06x}-{s % 7}_obj"
        poses = []
        for _ in range(frames):
            q, _ = np.linalg.qr(rng.standard_normal((3, 3)))
            poses.append((q.tolist(), rng.normal(size=3).tolist()))
        for cam in ("left", "right"):
            for t in range(frames):
                ann = annotation(seq, cam, t, poses[t], rng)
                anns.append(ann)
                for rel in (ann["image"]["path"], ann["depth"]["path"]):
                    path = split / rel
                    path.parent.mkdir(parents=True, exist_ok=True)
                    path.touch()
    with gzip.open(split / "frame_annotations_train.jgz", "wt", encoding="utf8") as f:
        json.dump(anns, f)
    return len(anns)


CHILD = """
import gc, json, resource, sys, time, tracemalloc
t0 = time.perf_counter()
import ppmstereo
from ppmstereo.data.dynamic_replica import DynamicReplica
t1 = time.perf_counter()
tracemalloc.start() if {trace} else None
ds = DynamicReplica({root!r}, "train", sample_len=5)
t2 = time.perf_counter()
kept = tracemalloc.get_traced_memory()[0] if {trace} else None
tracemalloc.stop()
gc.collect()
rss = int(open("/proc/self/statm").read().split()[1]) * 4096
print(json.dumps({{"package": ppmstereo.__file__, "clips": len(ds), "import_s": t1 - t0, "build_s": t2 - t1,
                   "peak_rss_mib": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024,
                   "rss_after_mib": rss / 2**20, "dataset_mib": None if kept is None else kept / 2**20}}))
"""


def measure(root: Path, trace: bool) -> dict:
    code = CHILD.format(root=str(root), trace=trace)
    env = {**os.environ, "PYTHONPATH": str(ROOT)}  # this checkout's package, whatever is installed
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT, env=env)
    if done.returncode != 0:
        raise SystemExit(f"the build failed:\n{done.stderr[-3000:]}")
    return json.loads(done.stdout.strip().splitlines()[-1])


def parse_args(argv: Optional[list[str]] = None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--root", required=True, type=Path, help="where the fake tree is (built if missing)")
    p.add_argument("--sequences", type=int, default=484, help="sequences (DR train: 484)")
    p.add_argument("--frames", type=int, default=300, help="stereo frames a sequence (DR: 300)")
    p.add_argument("--runs", type=int, default=3, help="constructions, the first a cold start")
    p.add_argument("--tracemalloc", action="store_true", help="also the dataset's size (slower builds)")
    return p.parse_args(argv)


def main(argv: Optional[list[str]] = None) -> None:
    args = parse_args(argv)
    index = args.root / "train" / "frame_annotations_train.jgz"
    if not index.is_file():
        tick = time.perf_counter()
        n = build_tree(args.root, args.sequences, args.frames)
        print(f"built {n} annotations and {2 * n} empty files under {args.root} in {time.perf_counter() - tick:.0f} s")
    for cached in (args.root / "train").glob(".ppmstereo*"):
        cached.unlink()  # a cold start
    print(f"index {index}: {index.stat().st_size / 2**20:.1f} MiB gzip")
    for run in range(args.runs):
        result = measure(args.root, args.tracemalloc)
        print(json.dumps({"run": run, "cold": run == 0, **result}))


if __name__ == "__main__":
    main()
