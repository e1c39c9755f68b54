"""Which checkpoint the demo runs, and what its weights were trained on."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any, Optional, Union

import torch
from torch import nn

from ppmstereo.checkpoint import load_checkpoint
from ppmstereo.demo.errors import DemoError
from ppmstereo.errors import UserError
from ppmstereo.model_loading import build_model_from_checkpoint
from ppmstereo.runtime import newest_checkpoint as runtime_newest_checkpoint

PathLike = Union[str, Path]

SYNTHETIC_NOTE = (
    "note: {path} was trained only on the synthetic data (data.train: synthetic); on real video "
    "expect poor disparities, use converted released PPMStereo weights for real footage"
)


def newest_checkpoint(runs_dir: PathLike = "runs") -> Path:
    """The newest ``<runs_dir>/*/checkpoints/last.pt`` (``ppmstereo.runtime.newest_checkpoint``).

    Raises:
        DemoError: naming the folder when there is none.
    """
    try:
        return runtime_newest_checkpoint(runs_dir, hint="or pass --checkpoint PATH")
    except UserError as exc:
        raise DemoError(str(exc)) from None


def training_datasets(cfg: Any) -> list[str]:
    """Names of the datasets in a stored config's ``data.train`` section."""
    data = cfg.get("data") if hasattr(cfg, "get") else None
    specs = data.get("train") if data is not None else None
    return [str(spec.get("name")) for spec in specs] if specs else []


@dataclass(frozen=True)
class WeightsOrigin:
    """Where a checkpoint's weights come from.

    Attributes:
        datasets: ``data.train`` dataset names of its stored config.
        converted_from: the converter's record (file name, architecture, ...) for converted
            released weights, whose stored ``data`` section is only the preset's default.
    """

    datasets: tuple[str, ...]
    converted_from: Optional[dict] = None

    @property
    def synthetic_only(self) -> bool:
        """Trained by us on the synthetic data alone (never true for converted weights)."""
        return self.converted_from is None and bool(self.datasets) and all(n == "synthetic" for n in self.datasets)

    def describe(self) -> str:
        if self.converted_from is not None:
            rec = self.converted_from
            return f"converted released weights ({rec.get('arch', '?')}, from {rec.get('file', '?')})"
        return f"trained on {', '.join(self.datasets) or 'unknown data'}"


def trained_only_on_synthetic(cfg: Any) -> bool:
    """True when every dataset of ``data.train`` in a stored config is ``synthetic``."""
    return WeightsOrigin(tuple(training_datasets(cfg))).synthetic_only


def load_model(path: PathLike, device: torch.device) -> tuple[nn.Module, Any, WeightsOrigin]:
    """The model of checkpoint ``path`` on ``device`` in eval mode, its stored config, its origin."""
    path = Path(path)
    if not path.is_file():
        raise DemoError(f"checkpoint not found: {path}")
    model, cfg = build_model_from_checkpoint(path, device)
    record = load_checkpoint(path).get("converted_from")
    origin = WeightsOrigin(tuple(training_datasets(cfg)), dict(record) if isinstance(record, dict) else None)
    return model, cfg, origin


__all__ = [
    "SYNTHETIC_NOTE",
    "WeightsOrigin",
    "load_model",
    "newest_checkpoint",
    "trained_only_on_synthetic",
    "training_datasets",
]
