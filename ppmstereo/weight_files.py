"""File -> state dict: the one reader of a weight file that is not a ppmstereo checkpoint.

The released checkpoints (the converter), the frozen parts' local files (ConvNeXt-V2-Tiny, Video
Depth Anything Small) and their wrappers all come through :func:`read_state_dict_file`. Accepted
layouts: a bare state dict ``{name: tensor}``, or one under ``"model"`` or ``"state_dict"`` (other
entries, e.g. optimizer state, ignored); wrapper prefixes (``module.`` of DataParallel / DDP,
``model.`` of the releases' evaluation wrappers) are removed only when *every* name carries them,
so a network whose own submodule is called ``model`` is never mangled. The file is read with
``torch.load(weights_only=True)``: tensors and plain values only, never pickled code. A leaf of
the package (torch and the error types only).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Mapping, Union

import torch

from ppmstereo.errors import UserError
from ppmstereo.state_dict import format_keys

STATE_DICT_KEYS = ("model", "state_dict")
RELEASE_PREFIXES = ("module.", "model.")


class WeightFileError(UserError):
    """A weight file is missing, unreadable or holds no state dict of tensors (one line, naming it)."""


def _first_line(exc: BaseException) -> str:
    text = str(exc).strip()
    return text.splitlines()[0] if text else type(exc).__name__


def read_state_dict_file(path: Union[str, Path], *, what: str = "weight file",
                         prefixes: tuple[str, ...] = RELEASE_PREFIXES) -> dict[str, torch.Tensor]:
    """The tensors of ``path`` on the CPU, common ``prefixes`` removed.

    Args:
        what: the file's kind in messages (``released checkpoint``, ...).

    Raises:
        WeightFileError: naming ``path`` when it is missing, unreadable, or holds no state dict of tensors.
    """
    path = Path(path)
    if not path.is_file():
        raise WeightFileError(f"{what} not found: {path}")
    try:
        raw = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:  # truncated zip, not a torch file, or pickled objects
        raise WeightFileError(f"cannot read {what} {path}: {_first_line(exc)}") from exc
    return strip_common_prefixes(_find_state_dict(raw, path), prefixes)


def _find_state_dict(raw: Any, path: Path) -> dict[str, torch.Tensor]:
    """The bare state dict, or the one under ``model`` / ``state_dict``; all values tensors."""
    if isinstance(raw, Mapping):
        for key in STATE_DICT_KEYS:
            if isinstance(raw.get(key), Mapping):
                raw = raw[key]
                break
    if not isinstance(raw, Mapping) or not raw:
        kind = "an empty dict" if isinstance(raw, Mapping) else type(raw).__name__
        raise WeightFileError(f"{path} holds {kind}, not a state dict (bare, or under 'model' / 'state_dict')")
    bad = [str(k) for k, v in raw.items() if not isinstance(k, str) or not isinstance(v, torch.Tensor)]
    if bad:
        raise WeightFileError(f"{path} is not a state dict of tensors: {len(bad)} non-tensor entries [{format_keys(bad)}]")
    return dict(raw)


def strip_common_prefixes(state: Mapping[str, torch.Tensor],
                          prefixes: tuple[str, ...] = RELEASE_PREFIXES) -> dict[str, torch.Tensor]:
    """Remove a prefix of ``prefixes`` while every name starts with the same one of them and goes on after it."""
    names = list(state)
    depth = 0
    while True:
        prefix = next((p for p in prefixes if all(n.startswith(p, depth) and len(n) > depth + len(p) for n in names)),
                      None)
        if prefix is None:
            break
        depth += len(prefix)
    return {name[depth:]: value for name, value in state.items()}


__all__ = ["RELEASE_PREFIXES", "STATE_DICT_KEYS", "WeightFileError", "read_state_dict_file", "strip_common_prefixes"]
