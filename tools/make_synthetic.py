"""Write a synthetic split to disk in the SceneFlow or Sintel layout (to exercise the real loaders).

Example::

    python tools/make_synthetic.py --out datasets/synthetic_sf --split test --layout sceneflow
    python evaluate.py --config configs/eval/... data.roots.sceneflow=datasets/synthetic_sf
"""

from __future__ import annotations

import argparse
from typing import Optional, Sequence

from ppmstereo.data.synthetic import export_split


def main(argv: Optional[Sequence[str]] = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", required=True, help="output root (data.roots.sceneflow / data.roots.sintel)")
    parser.add_argument("--split", default="test", choices=["train", "val", "test"])
    parser.add_argument("--layout", default="sceneflow", choices=["sceneflow", "sintel"])
    parser.add_argument("--num", type=int, default=4, help="number of sequences")
    parser.add_argument("--frames", type=int, default=10, help="frames per sequence")
    parser.add_argument("--height", type=int, default=64)
    parser.add_argument("--width", type=int, default=128)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args(argv)
    names = export_split(args.out, args.layout, args.split, args.num, args.frames, args.height, args.width, args.seed)
    print(f"wrote {len(names)} {args.split} sequences of {args.frames} frames in the {args.layout} layout to {args.out}")


if __name__ == "__main__":
    main()
