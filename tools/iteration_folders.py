"""Which folders of the package one refinement iteration runs code from, and how often it crosses
between them: the Python functions of ``ppmstereo/`` called during the first ``_iteration`` of a
forward pass of the tiny preset (1, 3, 3, 64, 128), read with ``sys.setprofile``.

    python tools/iteration_folders.py [--root DIR]      (DIR: a checkout to measure, default this one)
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path


def _trace(root: Path) -> list[str]:
    """The folders (relative to the repository) of the package functions called, in call order."""
    sys.path.insert(0, str(root))
    sys.meta_path[:] = [f for f in sys.meta_path if "editable" not in repr(f)]  # this checkout's, not the installed one
    import torch

    from ppmstereo.config import load_config
    try:
        from ppmstereo.networks import build_model
    except ImportError:  # a checkout from before model.network
        from ppmstereo.model import build_model

    cfg = load_config(str(root / "configs" / "model" / "ppmstereo_tiny.yaml"))
    torch.manual_seed(0)
    model = build_model(cfg.model).eval()
    package = str(root / "ppmstereo")
    calls: list[str] = []
    depth = [0]

    def profile(frame, event, arg):  # noqa: ANN001 (sys.setprofile's signature)
        name, file = frame.f_code.co_name, frame.f_code.co_filename
        if event == "call" and name == "_iteration" and not depth[0]:
            depth[0] = 1
        elif depth[0] and event == "call" and file.startswith(package):
            calls.append(str(Path(file).parent.relative_to(root)))
        elif depth[0] and event == "return" and name == "_iteration":
            depth[0] = -1  # the first iteration only
            sys.setprofile(None)

    left = torch.rand(1, 3, 3, 64, 128) * 255
    sys.setprofile(profile)
    try:
        with torch.no_grad():
            model(left, left, iters=2)
    finally:
        sys.setprofile(None)
    return calls


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--root", default=str(Path(__file__).resolve().parents[1]))
    calls = _trace(Path(parser.parse_args(argv).root).resolve())
    crossings = sum(a != b for a, b in zip(calls, calls[1:]))
    print(f"folders: {sorted(set(calls))}; calls: {len(calls)}; crossings between folders: {crossings}")


if __name__ == "__main__":
    main()
