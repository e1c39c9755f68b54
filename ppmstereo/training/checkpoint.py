"""Training-only checkpoint state: RNG capture/restore for exact resume.

Reading and writing checkpoints lives in :mod:`ppmstereo.checkpoint` (below training,
evaluation, the converter and the demo); its names are re-exported here so that older imports
(``from ppmstereo.training.checkpoint import save_checkpoint``) keep working.

Payload keys written by the training loop, besides ``format``/``version``/``config``/``model``::

    optimizer, scheduler, scaler   their state dicts (scaler may be None)
    step                 optimizer steps taken (skipped non-finite steps included)
    data_position        {"epoch": int, "index": int}: batches already consumed in that epoch
    rng, rng_per_rank    capture_rng_state() output (rank 0's, and every rank's)
    world_size           processes of the run that wrote it
    nonfinite_streak, nonfinite_total   non-finite-loss counters
"""

from __future__ import annotations

import random
from typing import Any, Mapping, Optional

import numpy as np
import torch

from ppmstereo.checkpoint import (  # noqa: F401  (re-exported: the old import path)
    FORMAT_TAG,
    FORMAT_VERSION,
    CheckpointError,
    compare_state_dict,
    extract_state_dict,
    load_checkpoint,
    load_pretrained,
    load_state_dict_strict,
    save_checkpoint,
    save_model_checkpoint,
    stored_config,
    strip_wrapper_prefixes,
    unwrap_model,
)


def capture_rng_state() -> dict[str, Any]:
    """Python, NumPy, torch CPU and (if CUDA is in use) current-GPU RNG states, checkpointable.

    NumPy's array state is stored as a tensor so the checkpoint loads with ``weights_only``.
    """
    np_state = np.random.get_state()
    state: dict[str, Any] = {
        "python": _to_lists(random.getstate()),
        "numpy": {
            "kind": np_state[0],
            "keys": torch.from_numpy(np_state[1].astype(np.int64)),
            "pos": int(np_state[2]),
            "has_gauss": int(np_state[3]),
            "cached_gaussian": float(np_state[4]),
        },
        "torch": torch.get_rng_state(),
    }
    if torch.cuda.is_available() and torch.cuda.is_initialized():
        # This process's device only: touching every visible GPU would open a context on each.
        state["cuda"] = torch.cuda.get_rng_state()
    return state


def restore_rng_state(state: Mapping[str, Any]) -> None:
    """Inverse of :func:`capture_rng_state`; the CUDA state goes to the current device."""
    random.setstate(_to_tuples(state["python"]))
    npst = state["numpy"]
    keys = npst["keys"].numpy().astype(np.uint32)
    np.random.set_state(
        (npst["kind"], keys, npst["pos"], npst["has_gauss"], npst["cached_gaussian"])
    )
    torch.set_rng_state(state["torch"].cpu())
    cuda_state: Optional[torch.Tensor] = state.get("cuda")
    if isinstance(cuda_state, torch.Tensor) and torch.cuda.is_available():
        torch.cuda.set_rng_state(cuda_state.cpu())


def _to_lists(value: Any) -> Any:
    if isinstance(value, (tuple, list)):
        return [_to_lists(v) for v in value]
    return value


def _to_tuples(value: Any) -> Any:
    if isinstance(value, list):
        return tuple(_to_tuples(v) for v in value)
    return value


__all__ = [
    "FORMAT_TAG",
    "FORMAT_VERSION",
    "CheckpointError",
    "capture_rng_state",
    "compare_state_dict",
    "extract_state_dict",
    "load_checkpoint",
    "load_pretrained",
    "load_state_dict_strict",
    "restore_rng_state",
    "save_checkpoint",
    "save_model_checkpoint",
    "stored_config",
    "strip_wrapper_prefixes",
    "unwrap_model",
]


def __getattr__(name: str) -> Any:
    """Names that moved (``build_model_from_checkpoint``): as :mod:`ppmstereo.checkpoint` serves them."""
    import ppmstereo.checkpoint as _checkpoint

    return getattr(_checkpoint, name)
