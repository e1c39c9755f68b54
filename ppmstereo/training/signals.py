"""Stop signals: a stopped or requeued job saves ``last.pt`` at the next step boundary and exits.

SLURM sends SIGTERM before it kills a job, and the shipped job scripts (``scripts/slurm/``) get
SIGUSR1 ahead of the time limit and forward it through torchrun, which passes it to its workers
(docs/cluster.md). The handler only records the signal; the training loop checks the flag after
every step and between validation sequences (all ranks together, so they stop at the same
point), writes the checkpoint, records ``stopped`` in ``status.json`` and ends the run, exit 0.
"""

from __future__ import annotations

import signal
import threading
from typing import Optional, Sequence


class TrainingStopped(Exception):
    """The run stopped early, on a signal, after saving ``last.pt``; ``signal`` names it (None:
    the signal reached another rank only)."""

    def __init__(self, message: str, signal: Optional[str] = None) -> None:
        super().__init__(message)
        self.signal = signal


class StopRequest:
    """Which stop signal arrived (``requested``), with the handlers it replaced."""

    def __init__(self) -> None:
        self.requested: Optional[str] = None
        self._previous: dict[int, object] = {}

    @classmethod
    def install(cls, names: Sequence[str]) -> "StopRequest":
        """Handle the signals ``names`` (e.g. ``SIGTERM``); outside the main thread none are."""
        stop = cls()
        if threading.current_thread() is not threading.main_thread():
            return stop
        for name in names:
            number = getattr(signal, str(name), None)
            if not isinstance(number, signal.Signals):
                raise ValueError(f"train.stop_signals: unknown signal {name!r}")
            stop._previous[number] = signal.signal(number, stop._handle)
        return stop

    def _handle(self, number: int, frame: object) -> None:
        self.requested = signal.Signals(number).name

    def uninstall(self) -> None:
        for number, handler in self._previous.items():
            signal.signal(number, handler)
        self._previous.clear()


__all__ = ["StopRequest", "TrainingStopped"]
