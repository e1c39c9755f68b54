"""The training process's bundle: model, optimizer, schedule, data, logger and stop state.

A record of its own (built by :func:`ppmstereo.training.loop.build_trainer`) so that the modules
the loop calls (checkpoints, validation, the step log, weight averaging) read it without importing
the loop: the training package has no circle.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Optional

import torch
from omegaconf import DictConfig
from torch import nn
from torch.utils.data import DataLoader

from ppmstereo.state_dict import unwrap_model
from ppmstereo.training.distributed import DistInfo, ResumableShardSampler
from ppmstereo.training.logging import RunLogger
from ppmstereo.training.seeded_dataset import SeededDataset
from ppmstereo.training.signals import StopRequest
from ppmstereo.weight_average import WeightAverage


@dataclass
class Trainer:
    """Everything one process needs to train; built by :func:`build_trainer`."""

    cfg: DictConfig
    info: DistInfo
    run_dir: Path
    model: nn.Module  # possibly DDP- and/or compile-wrapped
    loss_fn: Any
    optimizer: torch.optim.Optimizer
    scheduler: Any
    scaler: Optional[torch.amp.GradScaler]
    dataset: SeededDataset
    sampler: ResumableShardSampler
    loader: DataLoader
    logger: RunLogger
    meter: dict = field(default_factory=dict)
    last_logged: dict = field(default_factory=dict)  # the progress bar's loss, from the last logging step
    stop: Optional[StopRequest] = None  # stop signals (SIGTERM, SIGUSR1) seen by this process
    average: Optional[WeightAverage] = None  # train.ema_decay > 0: set once the weights are loaded

    @property
    def bare_model(self) -> nn.Module:
        return unwrap_model(self.model)

    @property
    def checkpoint_dir(self) -> Path:
        return self.run_dir / "checkpoints"


__all__ = ["Trainer"]
