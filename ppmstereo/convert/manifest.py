"""Tensor manifests: every tensor name, shape and dtype of a released network, as JSON.

Format (one file per released network, under ``manifests/``)::

    {"source": "<repository @commit, constructor call>",
     "num_tensors": 573, "num_elements": 67232018,
     "tensors": [["fnet.conv1.weight", [64, 3, 7, 7], "float32"], ...]}

The order of ``tensors`` is the released ``state_dict()`` order. The packaged manifests are
facts about the releases; the converter and its tests read them without any network.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Union

from ppmstereo.convert.errors import ConversionError

MANIFESTS_DIR = Path(__file__).resolve().parent / "manifests"


@dataclass(frozen=True)
class TensorEntry:
    """One tensor of a manifest."""

    name: str
    shape: tuple[int, ...]
    dtype: str

    @property
    def numel(self) -> int:
        return math.prod(self.shape)


@dataclass(frozen=True)
class Manifest:
    """The tensors of one released network, in state-dict order."""

    source: str
    tensors: tuple[TensorEntry, ...]

    @property
    def num_tensors(self) -> int:
        return len(self.tensors)

    @property
    def num_elements(self) -> int:
        return sum(t.numel for t in self.tensors)

    @property
    def names(self) -> list[str]:
        return [t.name for t in self.tensors]

    def shapes(self) -> dict[str, tuple[int, ...]]:
        """``{name: shape}`` in manifest order."""
        return {t.name: t.shape for t in self.tensors}


def read_manifest(path: Union[str, Path]) -> Manifest:
    """Read and validate a manifest file (counts match the header, names unique).

    Raises:
        ConversionError: one line naming ``path`` and what is wrong.
    """
    path = Path(path)
    try:
        data = json.loads(path.read_text())
    except FileNotFoundError:
        raise ConversionError(f"manifest not found: {path}") from None
    except (OSError, ValueError) as exc:
        raise ConversionError(f"cannot read manifest {path}: {exc}") from None
    return manifest_from_dict(data, str(path))


def manifest_from_dict(data: Any, origin: str = "<manifest>") -> Manifest:
    """Build a :class:`Manifest` from parsed JSON, checking its structure and header counts."""
    if not isinstance(data, dict) or not {"source", "tensors"} <= set(data):
        raise ConversionError(f"manifest {origin}: expected an object with 'source' and 'tensors'")
    tensors = tuple(_entry(item, origin) for item in data["tensors"])
    manifest = Manifest(source=str(data["source"]), tensors=tensors)
    names = manifest.names
    if len(set(names)) != len(names):
        dupes = sorted({n for n in names if names.count(n) > 1})
        raise ConversionError(f"manifest {origin}: duplicate tensor names {dupes[:5]}")
    for key, actual in (
        ("num_tensors", manifest.num_tensors),
        ("num_elements", manifest.num_elements),
    ):
        if key in data and int(data[key]) != actual:
            raise ConversionError(
                f"manifest {origin}: header {key}={data[key]} but the list has {actual}"
            )
    return manifest


def _entry(item: Any, origin: str) -> TensorEntry:
    """One ``[name, shape, dtype]`` row."""
    try:
        name, shape, dtype = item
        entry = TensorEntry(str(name), tuple(int(s) for s in shape), str(dtype))
    except (TypeError, ValueError):
        raise ConversionError(
            f"manifest {origin}: bad tensor row {item!r}, want [name, shape, dtype]"
        ) from None
    if any(s < 0 for s in entry.shape):
        raise ConversionError(f"manifest {origin}: negative size in {item!r}")
    return entry


def packaged_manifest(name: str) -> Manifest:
    """A manifest shipped with the package: ``manifests/<name>.json`` (e.g. ``"dynamicstereo"``)."""
    path = MANIFESTS_DIR / f"{name}.json"
    if not path.is_file():
        known = sorted(p.stem for p in MANIFESTS_DIR.glob("*.json"))
        raise ConversionError(f"no packaged manifest {name!r}; known: {known}")
    return read_manifest(path)


__all__ = [
    "MANIFESTS_DIR",
    "Manifest",
    "TensorEntry",
    "manifest_from_dict",
    "packaged_manifest",
    "read_manifest",
]
