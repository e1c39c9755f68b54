"""Stop signals: a preempted or requeued job saves ``last.pt`` at the next step boundary and exits.

SLURM sends SIGTERM before it kills a job (and can send SIGUSR1 ahead of its time limit with
``#SBATCH --signal=USR1@120``); torchrun forwards SIGTERM to its workers. The handler only
records the signal; the training loop checks the flag after every step (all ranks together, so
they stop at the same step), writes the checkpoint and ends the run cleanly.
"""

from __future__ import annotations

import signal
import threading
from typing import Optional, Sequence


class TrainingStopped(Exception):
    """The run stopped early, on a signal, after saving ``last.pt``."""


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
