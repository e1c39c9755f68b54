"""Disparity, depth and point clouds of a rectified stereo video: ``python scripts/demo.py --help``.

With no arguments it runs the newest ``runs/*/checkpoints/last.pt`` on a short synthetic clip.
Bad input (missing or unreadable files, views of different sizes or lengths) ends with one line
on stderr and exit status 2. The logic lives in :mod:`ppmstereo.demo`.
"""

from __future__ import annotations

from ppmstereo.cli import run_cli
from ppmstereo.demo.app import run

if __name__ == "__main__":
    run_cli(run)
