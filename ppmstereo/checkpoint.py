"""Self-describing, atomically written checkpoints: the one place that reads and writes them.

Training, evaluation, the converter (:mod:`ppmstereo.convert`) and any demo go through this
module; it sits below all of them and imports no model code. The state-dict helpers it uses live in
:mod:`ppmstereo.state_dict`; :func:`ppmstereo.model_loading.build_model_from_checkpoint` rebuilds a
model from a checkpoint.

A checkpoint is a dict written with :func:`torch.save`::

    format, version   FORMAT_TAG and FORMAT_VERSION (added by save_checkpoint)
    config            OmegaConf.to_container(resolved cfg): enough to rebuild the model
    model             state dict of the bare model (no "module." / "_orig_mod." prefixes)
    ...               anything else the writer adds: training state (see
                      ppmstereo.training.checkpoint), or ``converted_from`` (ppmstereo.convert)

Weights are always loaded strictly. A missing, unexpected or mis-shaped tensor is a one-line
:class:`CheckpointError` that counts and lists the keys; nothing is loaded with ``strict=False``
unless the caller asked for exactly those missing/unexpected keys (:func:`load_pretrained`).
"""

from __future__ import annotations

import os
import tempfile
from pathlib import Path
from typing import Any, Mapping, Union

import torch
from omegaconf import DictConfig, OmegaConf
from torch import nn

from ppmstereo.config import ConfigError, config_from_dict
from ppmstereo.errors import UserError
from ppmstereo.state_dict import compare_state_dict, describe_key_report, strip_wrapper_prefixes, unwrap_model

FORMAT_TAG = "ppmstereo-checkpoint"
FORMAT_VERSION = 1

PathLike = Union[str, os.PathLike]



class CheckpointError(UserError):
    """A checkpoint is missing, truncated, corrupt, not ours, or does not fit the model."""


# ---- writing -----------------------------------------------------------------------------------


def save_checkpoint(path: PathLike, payload: Mapping[str, Any]) -> Path:
    """Write ``payload`` to ``path`` atomically and return the path.

    The data goes to a temporary file in the same directory, is flushed and fsynced, and then
    replaces ``path`` with :func:`os.replace`, so a crash leaves either the old file or the new
    one, never a partial file. ``format`` and ``version`` tags are added.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    data = {"format": FORMAT_TAG, "version": FORMAT_VERSION, **payload}
    fd, tmp_name = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as handle:
            torch.save(data, handle)
            handle.flush()
            os.fsync(handle.fileno())
        os.replace(tmp_name, path)
    except BaseException:
        Path(tmp_name).unlink(missing_ok=True)
        raise
    _fsync_dir(path.parent)
    return path


def save_model_checkpoint(
    path: PathLike, state_dict: Mapping[str, torch.Tensor], cfg: DictConfig, **extra: Any
) -> Path:
    """Write a weights-only checkpoint: ``state_dict`` with the resolved ``cfg`` that builds it.

    ``extra`` entries (e.g. ``converted_from``) are stored beside them. The file loads with
    :func:`build_model_from_checkpoint`, ``evaluate.py checkpoint=PATH`` and
    ``train.init_weights=PATH``.
    """
    reserved = {"format", "version", "config", "model"} & set(extra)
    if reserved:
        raise ValueError(f"save_model_checkpoint: extra keys {sorted(reserved)} are reserved")
    payload = {
        "config": OmegaConf.to_container(cfg, resolve=True),
        "model": dict(state_dict),
        **extra,
    }
    return save_checkpoint(path, payload)


def _fsync_dir(directory: Path) -> None:
    """Make the rename durable (POSIX); a no-op where directories cannot be opened."""
    try:
        fd = os.open(directory, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


# ---- reading -----------------------------------------------------------------------------------


def load_checkpoint(path: PathLike, map_location: Any = "cpu", mmap: bool = False) -> dict:
    """Read a checkpoint written by :func:`save_checkpoint`.

    ``mmap=True`` maps the tensors from the file instead of reading them: for callers that need
    only the config and records (a label), not the weights.

    Raises:
        CheckpointError: naming ``path``, if the file is missing, truncated or corrupt, is not a
            ppmstereo checkpoint, or has a newer format version.
    """
    path = Path(path)
    if not path.is_file():
        raise CheckpointError(f"checkpoint not found: {path}")
    payload = read_torch_file(path, map_location, mmap)
    if not is_ppmstereo_checkpoint(payload):
        raise CheckpointError(
            f"{path} is not a ppmstereo checkpoint (no format tag {FORMAT_TAG!r}); "
            "convert released weights with scripts/convert_checkpoint.py, or fine-tune from "
            "foreign weights with train.init_weights"
        )
    version = payload.get("version")
    if not isinstance(version, int) or version > FORMAT_VERSION:
        raise CheckpointError(
            f"{path} has checkpoint format version {version!r}; this code reads <= {FORMAT_VERSION}"
        )
    return payload


def is_ppmstereo_checkpoint(payload: Any) -> bool:
    """Whether a loaded object carries our format tag."""
    return isinstance(payload, dict) and payload.get("format") == FORMAT_TAG


def read_torch_file(path: Path, map_location: Any = "cpu", mmap: bool = False) -> Any:
    """``torch.load`` (tensors and plain values only); any failure is one :class:`CheckpointError`."""
    if path.stat().st_size == 0:
        raise CheckpointError(f"checkpoint {path} is empty (0 bytes); was the save interrupted?")
    try:
        # weights_only: our payload holds only tensors and plain Python values, so no pickled code.
        return torch.load(path, map_location=map_location, weights_only=True, mmap=mmap)
    except Exception as exc:  # zip/pickle/EOF errors of a truncated or corrupt file
        raise CheckpointError(
            f"cannot read checkpoint {path} (truncated or corrupt?): {first_line(exc)}"
        ) from exc


def first_line(exc: BaseException) -> str:
    """The first non-empty line of an exception's message, or its type name."""
    text = str(exc).strip()
    return text.splitlines()[0] if text else type(exc).__name__


def stored_config(payload: Mapping[str, Any], path: PathLike = "<checkpoint>") -> DictConfig:
    """The resolved config inside a checkpoint payload, validated against today's schema."""
    if "config" not in payload or "model" not in payload:
        raise CheckpointError(f"checkpoint {path} lacks its config or model weights")
    try:
        cfg = config_from_dict(payload["config"])
    except ConfigError as exc:
        raise CheckpointError(f"checkpoint {path}: stored config no longer valid: {exc}") from exc
    return cfg


# ---- state dicts -------------------------------------------------------------------------------


def load_state_dict_strict(model: nn.Module, state: Mapping[str, Any], source: str) -> None:
    """Load ``state`` into ``model`` (unwrapped) strictly, or raise a one-line error.

    Args:
        source: what the weights are, for the message (e.g. ``"checkpoint runs/x/last.pt"``).

    Raises:
        CheckpointError: ``"<source> does not fit the model: 2 missing [...]; 1 unexpected
            [...]"``, every kind counted, long lists truncated.
    """
    bare = unwrap_model(model)
    report = compare_state_dict(bare, state)
    if any(report.values()):
        raise CheckpointError(f"{source} does not fit the model: {describe_key_report(report)}")
    bare.load_state_dict(state, strict=True)


# ---- fine-tuning init --------------------------------------------------------------------------


def load_pretrained(
    model: nn.Module, path: PathLike, allow_missing: bool = False, allow_unexpected: bool = False
) -> dict[str, list[str]]:
    """Initialise ``model`` from the weights in ``path`` for fine-tuning (not a resume).

    ``path`` is a ppmstereo checkpoint (a training run's or a converted release's) or a file
    holding a plain state dict (optionally under a ``"model"`` or ``"state_dict"`` key). Only
    the weights are used: optimizer, step and RNG states are ignored. Shape mismatches are
    always an error; missing (in the model but not the file) and unexpected (in the file but
    not the model) keys are errors unless explicitly allowed.

    Returns:
        ``{"missing": [...], "unexpected": [...], "mismatched": []}``, for the run's log.
    """
    path = Path(path)
    if not path.is_file():
        raise CheckpointError(f"init_weights checkpoint not found: {path}")
    raw = read_torch_file(path, "cpu")
    state = extract_state_dict(raw, path)
    bare = unwrap_model(model)
    report = compare_state_dict(bare, state)
    refused = {
        "missing": report["missing"] if not allow_missing else [],
        "unexpected": report["unexpected"] if not allow_unexpected else [],
        "mismatched": report["mismatched"],
    }
    if any(refused.values()):
        raise CheckpointError(
            f"init_weights {path} does not match the model: {describe_key_report(refused)} "
            f"{_origin_hint(raw)}(set train.allow_missing_keys / train.allow_unexpected_keys to "
            "accept missing or unexpected keys)"
        )
    usable = {k: v for k, v in state.items() if k not in report["unexpected"]}
    if report["missing"] or report["unexpected"]:
        # Exactly the keys the caller allowed are skipped (checked above): not a silent strict=False.
        bare.load_state_dict(usable, strict=False)
    else:
        bare.load_state_dict(usable, strict=True)
    return report


def _origin_hint(raw: Any) -> str:
    """For a converted checkpoint, which preset its weights belong to (ends with a space)."""
    if is_ppmstereo_checkpoint(raw) and isinstance(raw.get("converted_from"), dict):
        arch = raw["converted_from"].get("arch")
        return f"(its weights are the {arch} preset's: train with configs/model/{arch}.yaml) "
    return ""


def extract_state_dict(raw: Any, path: PathLike) -> dict:
    """The tensor dict inside a weights file: ours, or a bare / ``model`` / ``state_dict`` one."""
    if is_ppmstereo_checkpoint(raw):
        raw = raw.get("model")
    elif isinstance(raw, dict):
        for key in ("model", "state_dict"):
            if isinstance(raw.get(key), dict):
                raw = raw[key]
                break
    if not isinstance(raw, dict) or not all(isinstance(v, torch.Tensor) for v in raw.values()):
        raise CheckpointError(f"{path} holds no state dict of tensors")
    return strip_wrapper_prefixes(raw)


__all__ = [
    "FORMAT_TAG",
    "FORMAT_VERSION",
    "CheckpointError",
    "extract_state_dict",
    "first_line",
    "is_ppmstereo_checkpoint",
    "load_checkpoint",
    "load_pretrained",
    "load_state_dict_strict",
    "read_torch_file",
    "save_checkpoint",
    "save_model_checkpoint",
    "stored_config",
]
