"""Convert a released PPMStereo / DynamicStereo checkpoint into a ppmstereo checkpoint.

    python scripts/convert_checkpoint.py --arch ppmstereo_official --src ppmstereo_dr_sf.pth --out checkpoints/ppmstereo_dr_sf.pt
    python scripts/convert_checkpoint.py --arch dynamicstereo --src dynamic_stereo_dr_sf.pth --out checkpoints/dynamicstereo_dr_sf.pt

One converted file per release file, i.e. per row of the paper's Table 1 (docs/reproduce.md): the
training setting (SF or DR + SF) is read from the release's file name, or given with ``--setting``,
and recorded, so that evaluation tables label the row.

Every released tensor is mapped exactly once onto the preset ``configs/model/<arch>.yaml``
(except the documented stored-but-unused ones), strictly; the output holds the resolved config
and a ``converted_from`` record (file name, SHA-256, architecture, manifest), and loads with
``python evaluate.py checkpoint=OUT``, ``train.init_weights=OUT`` and
``ppmstereo.model_loading.build_model_from_checkpoint(OUT)``. Errors are one line, exit code 2.
"""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Mapping, Optional, Sequence

from ppmstereo.cli import run_cli
from ppmstereo.convert.api import ARCHS, Architecture, convert_checkpoint


def parse_args(
    argv: Optional[Sequence[str]], archs: Mapping[str, Architecture]
) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--arch", required=True, choices=sorted(archs), help="the released network")
    parser.add_argument("--src", required=True, type=Path, help="released checkpoint file")
    parser.add_argument("--out", required=True, type=Path, help="ppmstereo checkpoint to write")
    parser.add_argument("--setting", choices=["sf", "dr_sf"], default=None,
                        help="training setting of the weights (default: from the release's file name)")
    parser.add_argument(
        "overrides",
        nargs="*",
        help="key=value overrides of the preset that keep the weights' shapes (e.g. model.test_iters=10)",
    )
    return parser.parse_args(argv)


def main(argv: Optional[Sequence[str]] = None, archs: Mapping[str, Architecture] = ARCHS) -> Path:
    """Parse the arguments, convert, print one summary line; returns the written path."""
    args = parse_args(argv, archs)
    out = convert_checkpoint(args.arch, args.src, args.out, archs=archs, overrides=args.overrides,
                             setting=args.setting)
    unused = len(archs[args.arch].spec.unused)
    print(
        f"wrote {out} ({args.arch} from {args.src.name}; {unused} stored-but-unused tensors dropped)"
    )
    return out


if __name__ == "__main__":
    run_cli(main)
