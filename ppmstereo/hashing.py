"""File digests (a leaf module): what the converter and the frozen-weight loaders record."""

from __future__ import annotations

import hashlib
from pathlib import Path
from typing import Union


def sha256_of(path: Union[str, Path], chunk: int = 1 << 20) -> str:
    """Hex SHA-256 of a file, read in chunks."""
    digest = hashlib.sha256()
    with open(path, "rb") as handle:
        for block in iter(lambda: handle.read(chunk), b""):
            digest.update(block)
    return digest.hexdigest()


__all__ = ["sha256_of"]
