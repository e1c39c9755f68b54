"""Reading a released checkpoint file into a plain ``{name: tensor}`` dict: the package's one
reader (:func:`ppmstereo.weight_files.read_state_dict_file`, its layouts and prefixes), with the
converter's error type."""

from __future__ import annotations

from pathlib import Path
from typing import Union

import torch

from ppmstereo.convert.errors import ConversionError
from ppmstereo.weight_files import WeightFileError, read_state_dict_file


def read_released_state_dict(path: Union[str, Path]) -> dict[str, torch.Tensor]:
    """The tensors of a released checkpoint, names without wrapper prefixes, on the CPU.

    Raises:
        ConversionError: one line naming ``path`` if it is missing, unreadable, or holds no
            state dict of tensors.
    """
    try:
        return read_state_dict_file(path, what="released checkpoint")
    except WeightFileError as exc:
        raise ConversionError(str(exc)) from exc.__cause__


__all__ = ["read_released_state_dict"]
