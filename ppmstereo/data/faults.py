"""What training does with a sample whose files are corrupt or missing (``data.on_error``).

``raise`` (default): the error stops the run, naming the file; the right choice until the data
has been checked (``scripts/check_dataset.py``). ``replace``: the sample is swapped for another
one chosen by a pure function of ``(seed, epoch, index, attempt)``, so a resumed run replaces it
the same way and exact resume stays exact; the replacement carries
``meta["replaced"] = {"index", "by", "error"}`` so the training loop counts and logs it, and
stops above ``data.max_replaced_fraction`` of the clips it has read. The PPMStereo release
substitutes silently; here every substitution is counted and named.
"""

from __future__ import annotations

from typing import Any, Callable

import numpy as np

from ppmstereo.data.errors import CorruptFileError

from ppmstereo.spec.choices import ON_ERROR  # noqa: E402,F401  (one table of every config choice)
MAX_ATTEMPTS = 8
FAULTS = (CorruptFileError, FileNotFoundError)


class TooManyBadSamples(CorruptFileError):
    """No readable replacement after ``MAX_ATTEMPTS`` draws, or too many replaced samples."""


def replacement_index(seed: int, epoch: int, index: int, attempt: int, length: int) -> int:
    """A deterministic other index in ``[0, length)`` (never ``index`` itself when length > 1)."""
    draw = int(np.random.SeedSequence([seed, epoch, index, attempt, 0x5EED]).generate_state(1)[0])
    other = draw % length
    return (other + 1) % length if other == index and length > 1 else other


def load_or_replace(load: Callable[[int], Any], index: int, length: int, seed: int, epoch: int,
                    on_error: str) -> Any:
    """``load(index)``; under ``on_error="replace"`` a faulty sample is swapped (module docstring)."""
    try:
        return load(index)
    except FAULTS as exc:
        if on_error != "replace":
            raise
        first = exc
    for attempt in range(1, MAX_ATTEMPTS + 1):
        other = replacement_index(seed, epoch, index, attempt, length)
        try:
            sample = load(other)
        except FAULTS:
            continue
        sample["meta"] = {**sample.get("meta", {}), "replaced": {"index": index, "by": other, "error": str(first)}}
        return sample
    raise TooManyBadSamples(f"sample {index} is unreadable ({first}) and so were {MAX_ATTEMPTS} replacements")


__all__ = ["FAULTS", "ON_ERROR", "TooManyBadSamples", "load_or_replace", "replacement_index"]
