"""Reading a released checkpoint file into a plain ``{name: tensor}`` dict.

Accepted layouts (what the releases and their training scripts write):

- a bare state dict ``{name: tensor}``;
- a dict holding it under ``"model"`` or ``"state_dict"`` (other entries, e.g. optimizer
  state, are ignored);
- names with wrapper prefixes ``module.`` (DataParallel / DDP) and/or ``model.`` (the releases'
  evaluation wrappers), in any nesting. A prefix is removed only when *every* name carries it,
  so a network whose own submodule is called ``model`` is never mangled.

The file is read with ``torch.load(weights_only=True)``: tensors and plain values only, never
pickled code.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Mapping, Union

import torch

from ppmstereo.checkpoint import first_line, format_keys
from ppmstereo.convert.errors import ConversionError

STATE_DICT_KEYS = ("model", "state_dict")
RELEASE_PREFIXES = ("module.", "model.")


def read_released_state_dict(path: Union[str, Path]) -> dict[str, torch.Tensor]:
    """The tensors of a released checkpoint, names without wrapper prefixes, on the CPU.

    Raises:
        ConversionError: one line naming ``path`` if it is missing, unreadable, or holds no
            state dict of tensors.
    """
    path = Path(path)
    if not path.is_file():
        raise ConversionError(f"released checkpoint not found: {path}")
    try:
        raw = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:  # truncated zip, not a torch file, or pickled objects
        raise ConversionError(f"cannot read released checkpoint {path}: {first_line(exc)}") from exc
    state = _find_state_dict(raw, path)
    return strip_common_prefixes(state)


def _find_state_dict(raw: Any, path: Path) -> dict[str, torch.Tensor]:
    """The bare state dict, or the one under ``model`` / ``state_dict``; all values tensors."""
    if isinstance(raw, Mapping):
        for key in STATE_DICT_KEYS:
            if isinstance(raw.get(key), Mapping):
                raw = raw[key]
                break
    if not isinstance(raw, Mapping) or not raw:
        kind = "an empty dict" if isinstance(raw, Mapping) else type(raw).__name__
        raise ConversionError(
            f"{path} holds {kind}, not a state dict (bare, or under 'model' / 'state_dict')"
        )
    bad = [
        str(k) for k, v in raw.items() if not isinstance(k, str) or not isinstance(v, torch.Tensor)
    ]
    if bad:
        raise ConversionError(
            f"{path} is not a state dict of tensors: {len(bad)} non-tensor entries [{format_keys(bad)}]"
        )
    return dict(raw)


def strip_common_prefixes(
    state: Mapping[str, torch.Tensor], prefixes: tuple[str, ...] = RELEASE_PREFIXES
) -> dict[str, torch.Tensor]:
    """Remove a prefix of ``prefixes`` (``module.`` / ``model.``) while every name starts with the
    same one of them and goes on after it."""
    names = list(state)
    depth = 0
    while True:
        prefix = next(
            (
                p
                for p in prefixes
                if all(n.startswith(p, depth) and len(n) > depth + len(p) for n in names)
            ),
            None,
        )
        if prefix is None:
            break
        depth += len(prefix)
    return {name[depth:]: value for name, value in state.items()}


__all__ = [
    "RELEASE_PREFIXES",
    "STATE_DICT_KEYS",
    "read_released_state_dict",
    "strip_common_prefixes",
]
