"""List what a recipe will read that is missing or corrupt, before a cluster job finds out.

    python scripts/check_dataset.py --config configs/train/dr_sceneflow.yaml
    python scripts/check_dataset.py --config configs/train/dr_sceneflow.yaml --full --shard 0/8

Every dataset of the splits the config's command reads is built as that command builds it
(:func:`splits_read`: ``test`` for an evaluation config, one that sets ``eval.name``, as every
``configs/eval`` preset does; otherwise ``train``, plus ``val`` unless ``train.val_every=-1``;
``--splits`` chooses others) (a missing root or a corrupt index fails there, named), then every file its clips
read is checked. The default, structural mode reads little of each file: PNG signature and final
IEND chunk, JPEG start and end markers, a PFM header against the file's size, a gzip file read
through to its CRC; ``--full`` decodes every image and disparity with the loaders' own readers.
``--shard i/n`` checks every n-th file from the i-th, for n parallel jobs. Exit code 1 if any
file is bad, each listed with its reason; ``--out`` also writes them as JSON.
"""

from __future__ import annotations

import argparse
import gzip
import json
import sys
from pathlib import Path
from typing import Any, Iterable, Iterator, Optional

from tqdm import tqdm

from ppmstereo.config import load_config
from ppmstereo.data import build_spec_dataset, io
from ppmstereo.data.errors import CorruptFileError

PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
PNG_END = b"IEND\xaeB`\x82"


def parse_args(argv: Optional[list[str]] = None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--config", required=True)
    p.add_argument("--splits", nargs="+", default=None, choices=["train", "val", "test"],
                   help="the splits to check (default: what the config's command reads: test for a config "
                        "that sets eval.name, else train, plus val unless train.val_every=-1)")
    p.add_argument("--full", action="store_true", help="decode every file (slow); default: structural checks")
    p.add_argument("--shard", default="0/1", help="i/n: check every n-th file from the i-th")
    p.add_argument("--out", help="also write the bad files as JSON here")
    p.add_argument("overrides", nargs="*", help="config key=value overrides")
    return p.parse_args(argv)


def splits_read(cfg: Any) -> list[str]:
    """The splits the config's command reads: ``test`` for an evaluation config (it sets
    ``eval.name``), else ``train`` plus ``val`` unless validation is off (``train.val_every=-1``)."""
    if cfg.eval.name:
        return ["test"]
    return ["train"] if cfg.train.val_every < 0 else ["train", "val"]


def _leaves(dataset: object) -> Iterator[object]:
    """The file-backed datasets under concatenations and repeats."""
    for part in getattr(dataset, "datasets", [dataset]):
        inner = getattr(part, "dataset", part)  # RepeatStereo
        if hasattr(inner, "datasets"):
            yield from _leaves(inner)
        else:
            yield inner


def clip_files(dataset: object) -> list[Path]:
    """Every file the clips of ``dataset`` read (images, GT, occlusion), sorted, once each."""
    files = set()
    for leaf in _leaves(dataset):
        for clip in getattr(leaf, "clips", []):
            lists = [clip.left, clip.right, clip.disparity or []]
            lists += [v for v in (clip.extra or {}).values() if isinstance(v, (list, tuple))]
            for paths in lists:  # the procedural dataset's clips name no files
                files.update(Path(p) for p in paths if isinstance(p, (str, Path)))
    return sorted(files)


def structural_fault(path: Path) -> Optional[str]:
    """Why ``path`` is bad by a cheap check of its structure, or None."""
    if not path.is_file():
        return "missing"
    size = path.stat().st_size
    if size == 0:
        return "empty"
    suffix = path.suffix.lower()
    with open(path, "rb") as f:
        head = f.read(64)
        f.seek(max(0, size - 12))
        tail = f.read()
    if suffix == ".png":
        if not head.startswith(PNG_SIGNATURE):
            return "not a PNG (signature)"
        if not tail.endswith(PNG_END):
            return "truncated PNG (no IEND chunk at the end)"
    elif suffix in (".jpg", ".jpeg"):
        if not head.startswith(b"\xff\xd8") or not tail.endswith(b"\xff\xd9"):
            return "truncated or not a JPEG (start/end markers)"
    elif suffix == ".pfm":
        return _pfm_fault(path, size)
    elif suffix in (".gz", ".jgz"):
        try:
            with gzip.open(path, "rb") as g:
                while g.read(1 << 20):
                    pass
        except (OSError, EOFError) as exc:
            return f"bad gzip ({exc})"
    return None


def _pfm_fault(path: Path, size: int) -> Optional[str]:
    """The header must parse and the file hold exactly its ``W x H x C`` floats."""
    with open(path, "rb") as f:
        try:
            channels, width, height, _ = io.read_pfm_header(f, path)
        except CorruptFileError as exc:
            return str(exc)
        expected = f.tell() + width * height * channels * 4
    if size != expected:
        return f"PFM of {width}x{height} needs {expected} bytes, the file has {size}"
    return None


def decode_fault(path: Path) -> Optional[str]:
    """Why ``path`` does not decode with the loaders' readers, or None (after the structural check)."""
    fault = structural_fault(path)
    if fault:
        return fault
    try:
        if path.suffix.lower() == ".pfm":
            io.read_pfm(path)
        elif path.suffix.lower() in (".png", ".jpg", ".jpeg"):
            io.decode_image(path)
    except (ValueError, OSError) as exc:
        return str(exc)
    return None


def check_files(files: Iterable[Path], full: bool = False, progress: bool = True) -> list[dict]:
    files = list(files)
    check = decode_fault if full else structural_fault
    bad = []
    for path in tqdm(files, desc="checking", unit="file", disable=not progress):
        fault = check(path)
        if fault:
            bad.append({"path": str(path), "fault": fault})
    return bad


def main(argv: Optional[list[str]] = None) -> int:
    args = parse_args(argv)
    try:
        index, count = (int(v) for v in args.shard.split("/"))
        assert 0 <= index < count
    except (ValueError, AssertionError):
        print(f"error: --shard must be i/n with 0 <= i < n, got {args.shard!r}", file=sys.stderr)
        return 2
    cfg = load_config(args.config, args.overrides)
    args.splits = args.splits or splits_read(cfg)
    bad, files = [], set()
    for split in args.splits:
        for spec in cfg.data[split]:
            try:
                files.update(clip_files(build_spec_dataset(cfg.data, split, spec)))
            except (ValueError, OSError) as exc:  # missing root, corrupt index, short sequence
                bad.append({"path": f"data.{split}: {spec.name} {spec.split}", "fault": str(exc).splitlines()[0]})
    mine = sorted(files)[index::count]
    print(f"{len(files)} files in {', '.join(args.splits)}; checking {len(mine)} (shard {index}/{count}, "
          f"{'full decode' if args.full else 'structural'})")
    bad += check_files(mine, full=args.full)
    for item in bad:
        print(f"BAD {item['path']}: {item['fault']}")
    print(f"{len(bad)} bad" if bad else "all good")
    if args.out:
        Path(args.out).write_text(json.dumps(bad, indent=1))
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
