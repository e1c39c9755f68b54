"""``convert_checkpoint``: a released checkpoint file -> a self-describing checkpoint of ours.

Steps, each failing with one line that names the file and the keys:

1. read the released file (:func:`~ppmstereo.convert.released.read_released_state_dict`);
2. check it against the architecture's manifest (same names, same shapes);
3. build our model from the architecture's preset (``configs/model/<arch>.yaml``);
4. map every tensor onto it (:func:`~ppmstereo.convert.mapping.convert_state_dict`) and load
   the result strictly, which proves that ``build_model_from_checkpoint`` will accept it;
5. write it atomically with the resolved config and a ``converted_from`` record.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Iterator, Mapping, Optional, Sequence, Union

import torch
from omegaconf import DictConfig

from ppmstereo.checkpoint import first_line, load_state_dict_strict, save_model_checkpoint
from ppmstereo.state_dict import describe_key_report
from ppmstereo.config import load_config
from ppmstereo.convert.errors import ConversionError
from ppmstereo.convert.manifest import MANIFESTS_DIR, Manifest, read_manifest
from ppmstereo.convert.mapping import MappingSpec, convert_state_dict
from ppmstereo.convert.released import read_released_state_dict
from ppmstereo.hashing import sha256_of
from ppmstereo.spec import catalog
from ppmstereo.spec.builtins import SETTINGS

PathLike = Union[str, Path]

# The model presets live in the repository's configs/, next to the package.
PRESETS_DIR = Path(__file__).resolve().parents[2] / "configs" / "model"


@dataclass(frozen=True)
class Architecture:
    """A released network the converter knows.

    Attributes:
        name: the ``--arch`` value.
        spec: its name map and stored-but-unused list.
        manifest: JSON file listing its released tensors (``convert.manifest`` format).
        preset: our model config that reproduces it.
    """

    name: str
    spec: MappingSpec
    manifest: Path
    preset: Path

    def load_manifest(self) -> Manifest:
        return read_manifest(self.manifest)


class _CatalogArchitectures(Mapping[str, Architecture]):
    """The catalog's released architectures (kind ``arch``, ``ppmstereo/spec/builtins.py``) as
    :class:`Architecture` records, read when asked (a plug-in's are there once it is imported)."""

    def __getitem__(self, name: str) -> Architecture:
        if name not in catalog.names("arch"):
            raise KeyError(name)
        entry = catalog.lookup("arch", name)
        return Architecture(name, entry.load(), MANIFESTS_DIR / entry.info.manifest, PRESETS_DIR / entry.info.preset)

    def __iter__(self) -> Iterator[str]:
        return iter(catalog.names("arch"))

    def __len__(self) -> int:
        return len(catalog.names("arch"))


ARCHS: Mapping[str, Architecture] = _CatalogArchitectures()


def convert_checkpoint(
    arch: str,
    src: PathLike,
    out: PathLike,
    *,
    archs: Mapping[str, Architecture] = ARCHS,
    overrides: Sequence[str] = (),
    setting: Optional[str] = None,
) -> Path:
    """Convert the released checkpoint ``src`` of ``arch`` into our checkpoint ``out``.

    Args:
        arch: a key of ``archs`` (``ppmstereo_official`` or ``dynamicstereo``).
        src: the released file (bare state dict, or under ``model`` / ``state_dict``).
        out: where to write ours; loads with ``build_model_from_checkpoint(out)``,
            ``evaluate.py checkpoint=out`` and ``train.init_weights=out``.
        archs: the known architectures (tests pass their own).
        overrides: ``key=value`` config overrides on top of the preset that do not change the
            weights' shapes (e.g. ``model.test_iters=10``); stored in the checkpoint's config.
        setting: the training setting, ``sf`` or ``dr_sf`` (Table 1's rows); default: read from
            the released file's name (its catalog entry's ``files``), else unrecorded.

    Returns:
        ``out`` as a :class:`~pathlib.Path`.

    Raises:
        ConversionError: one line naming the file, the architecture and the keys at fault.
    """
    architecture = get_architecture(arch, archs)
    src = Path(src)
    released = read_released_state_dict(src)
    manifest = architecture.load_manifest()
    check_against_manifest(released, manifest, src, arch)
    cfg = load_config(str(_existing(architecture.preset, arch)), overrides)
    model = _build(cfg, architecture.preset)
    converted = convert_state_dict(released, architecture.spec, model.state_dict())
    load_state_dict_strict(model, converted, f"converted {src} ({arch})")
    record = conversion_record(src, architecture, manifest)
    record["setting"] = training_setting(src, setting)
    return save_model_checkpoint(out, converted, cfg, converted_from=record)


def training_setting(src: Path, setting: Optional[str]) -> Optional[str]:
    """``SF`` / ``DR + SF``: the given ``setting``, else the one the release's file name says."""
    if setting is not None:
        if setting not in SETTINGS:
            raise ConversionError(f"--setting must be one of {sorted(SETTINGS)}, got {setting!r}")
        return SETTINGS[setting]
    published = {f: s for entry in catalog.entries("arch") for f, s in entry.info.files.items()}
    return published.get(src.name)


def get_architecture(arch: str, archs: Mapping[str, Architecture] = ARCHS) -> Architecture:
    """``archs[arch]``, or a one-line error listing the known names."""
    if arch not in archs:
        raise ConversionError(f"unknown architecture {arch!r}; known: {sorted(archs)}")
    return archs[arch]


def check_against_manifest(
    released: Mapping[str, torch.Tensor], manifest: Manifest, src: PathLike, arch: str
) -> None:
    """The released names and shapes must be exactly the manifest's (dtypes may differ)."""
    want = manifest.shapes()
    report = {
        "missing": [n for n in want if n not in released],
        "unexpected": sorted(n for n in released if n not in want),
        "mismatched": [
            f"{n}: file {tuple(t.shape)} vs manifest {want[n]}"
            for n, t in released.items()
            if n in want and tuple(t.shape) != want[n]
        ],
    }
    if any(report.values()):
        raise ConversionError(
            f"{src} is not the released {arch} network ({manifest.num_tensors} tensors): "
            f"{describe_key_report(report)}"
        )


def conversion_record(
    src: Path, architecture: Architecture, manifest: Manifest
) -> dict[str, object]:
    """The ``converted_from`` entry of a converted checkpoint (every ``unused`` name was present)."""
    return {
        "file": src.name,
        "sha256": sha256_of(src),
        "arch": architecture.name,
        "manifest": manifest.source,
        "spec": architecture.spec.name,
        "num_released_tensors": manifest.num_tensors,
        "dropped_unused": sorted(architecture.spec.unused_names),
    }


def _existing(preset: Path, arch: str) -> Path:
    if not preset.is_file():
        raise ConversionError(f"model preset of {arch} not found: {preset}")
    return preset


def _build(cfg: DictConfig, preset: Path) -> torch.nn.Module:
    """Our model of the preset; an invalid combination of sizes is a one-line error."""
    from ppmstereo.networks import build_model  # imported here: reading files needs no model code

    try:
        return build_model(cfg.model)
    except ValueError as exc:
        raise ConversionError(f"model preset {preset} does not build: {first_line(exc)}") from exc


__all__ = [
    "ARCHS",
    "PRESETS_DIR",
    "Architecture",
    "check_against_manifest",
    "conversion_record",
    "convert_checkpoint",
    "get_architecture",
    "sha256_of",
]
