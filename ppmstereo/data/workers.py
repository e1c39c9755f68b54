"""Loader worker set-up: one compute thread per worker, stop signals left to the main process.

PyTorch already limits each ``DataLoader`` worker to one intra-op thread; OpenCV does not, and
every worker would start a pool of all the machine's cores for its image decoding and resizing
(8 ranks x 8 workers on a 64-core node: 4096 threads competing for 64 cores).
``cv2.setNumThreads(0)`` runs OpenCV's functions on the calling thread.

torchrun forwards a stop signal to each worker's whole process group, loader workers included
(docs/cluster.md). A loader worker must survive it: the training process saves ``last.pt`` at
the next step boundary and still reads batches until then. So the workers ignore the stop
signals (``init_loader_worker(ignore=...)``) and are forked (:func:`loader_context`): a forked
worker runs the parent's flag-only handler until it ignores the signal, whereas a worker started
by ``spawn`` or ``forkserver`` (Python 3.14's default) would die of SIGUSR1's default action in
that window, and a forkserver process that got the signal would start no more workers.

A worker imports the config's plug-ins (``imports:``, ``ppmstereo/spec/plugins.py``) however it
was started: a forked one has them already; one started by ``spawn`` or ``forkserver`` finds a
plug-in file's classes by module name on the ``sys.path`` it inherits, and imports the rest here.
"""

from __future__ import annotations

import functools
import multiprocessing
import signal
from typing import Callable, Mapping, Optional, Sequence

import cv2

from ppmstereo.spec.plugins import import_plugins


def init_loader_worker(worker_id: int, ignore: Sequence[str] = (), imports: Sequence[Mapping[str, str]] = ()) -> None:
    """``DataLoader(worker_init_fn=...)``: OpenCV on the worker's own thread only; the signals
    named in ``ignore`` (e.g. ``SIGUSR1``) ignored; the resolved plug-ins ``imports`` imported."""
    cv2.setNumThreads(0)
    for name in ignore:
        signal.signal(getattr(signal, name), signal.SIG_IGN)
    import_plugins(imports)


def loader_worker_init(stop_signals: Sequence[str], imports: Sequence[Mapping[str, str]] = ()) -> Callable[[int], None]:
    """The ``worker_init_fn`` of a training loader whose process stops on ``stop_signals``, for a
    config whose resolved ``imports`` are ``imports``."""
    return functools.partial(init_loader_worker, ignore=tuple(str(s) for s in stop_signals),
                             imports=tuple(dict(item) for item in imports))


def loader_context(num_workers: int) -> Optional[str]:
    """``fork`` where the platform has it and the loader has workers, else the default."""
    if num_workers > 0 and "fork" in multiprocessing.get_all_start_methods():
        return "fork"
    return None


__all__ = ["init_loader_worker", "loader_context", "loader_worker_init"]
