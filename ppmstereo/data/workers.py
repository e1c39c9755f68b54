"""Loader worker set-up: one compute thread per worker, for torch and for OpenCV.

PyTorch already limits each ``DataLoader`` worker to one intra-op thread; OpenCV does not, and
every worker would start a pool of all the machine's cores for its image decoding and resizing
(8 ranks x 8 workers on a 64-core node: 4096 threads competing for 64 cores).
``cv2.setNumThreads(0)`` runs OpenCV's functions on the calling thread.
"""

from __future__ import annotations

import cv2


def init_loader_worker(worker_id: int) -> None:
    """``DataLoader(worker_init_fn=...)``: OpenCV on the worker's own thread only."""
    cv2.setNumThreads(0)


__all__ = ["init_loader_worker"]
