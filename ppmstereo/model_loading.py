"""Rebuild a model from a checkpoint: the stored config through :func:`build_model`, then the weights.

Above both :mod:`ppmstereo.checkpoint` (reading, writing, strict loading) and :mod:`ppmstereo.model`
(the builder), so neither imports the other.
"""

from __future__ import annotations

from typing import Any, Mapping, Union

import torch
from omegaconf import DictConfig, OmegaConf
from torch import nn

from ppmstereo.config import FROZEN_FILE_KEYS, with_updates
from ppmstereo.checkpoint import CheckpointError, PathLike, load_checkpoint, load_state_dict_strict, stored_config
from ppmstereo.networks import build_model
from ppmstereo.state_dict import strip_wrapper_prefixes
from ppmstereo.spec import catalog
from ppmstereo.weight_average import PAYLOAD_KEY, model_state


def build_model_from_checkpoint(
    path: PathLike, device: Union[str, torch.device] = "cpu", use_average: bool = True
) -> tuple[nn.Module, DictConfig]:
    """Rebuild the model from the resolved config stored in the checkpoint, load its weights.

    Works for training checkpoints and converted released weights alike. Weights are loaded
    strictly: any missing, unexpected or mis-shaped tensor is a one-line :class:`CheckpointError`.
    A training checkpoint with a weight average (``train.ema_decay``) loads the average unless
    ``use_average`` is false (:func:`ppmstereo.weight_average.model_state`).

    Returns:
        The model on ``device`` in eval mode, and the stored (resolved, read-only) config.
    """
    return model_from_payload(load_checkpoint(path), path, device, use_average)


def model_from_payload(
    payload: Mapping[str, Any], path: PathLike, device: Union[str, torch.device] = "cpu", use_average: bool = True
) -> tuple[nn.Module, DictConfig]:
    """:func:`build_model_from_checkpoint` of a checkpoint already read (:func:`load_checkpoint`
    of ``path``): a caller that also needs its records reads the file once."""
    cfg = stored_config(payload, path)
    model = build_model(without_frozen_files(cfg).model)
    try:
        state = strip_wrapper_prefixes(model_state(payload, use_average))
    except ValueError as exc:
        raise CheckpointError(f"checkpoint {path}: {exc}") from None
    load_state_dict_strict(model, state, f"checkpoint {path} (weights vs its own config)")
    return model.to(device).eval(), cfg


def without_frozen_files(cfg: DictConfig) -> DictConfig:
    """``cfg`` with every frozen part's weight file unset (:data:`FROZEN_FILE_KEYS`): a model
    rebuilt from a checkpoint takes those tensors from it, so the file, which may not exist on
    this machine, is not read again."""
    present = {k: None for k in FROZEN_FILE_KEYS if OmegaConf.select(cfg, k) is not None}
    return with_updates(cfg, present) if present else cfg


def network_name(model_cfg: Mapping[str, Any]) -> str:
    """``DynamicStereo`` for the DynamicStereo network (no memory, the plain context split, no
    confidence head), else ``PPMStereo``: which network a config builds, for tables."""
    memory = model_cfg.get("memory", {}) or {}
    context = model_cfg.get("context", {}) or {}
    update = model_cfg.get("update", {}) or {}
    if memory.get("policy") == "none" and context.get("kind") == "split" and not update.get("confidence", True):
        return "DynamicStereo"
    return "PPMStereo"


def checkpoint_label(path: PathLike, use_average: bool = True) -> str:
    """A table label for the model in a checkpoint: ``PPMStereo (released weights, DR + SF)`` for
    a converted release (its ``converted_from`` record; the training setting when recorded), ``DynamicStereo (ours)`` / ``PPMStereo
    (ours)`` for a trained one (its stored config; older files have nothing else), ``..., weight
    average)`` when its moving average is what :func:`build_model_from_checkpoint` loads."""
    payload = load_checkpoint(path, mmap=True)  # the config and records only: the weights stay on disk
    return payload_label(payload, use_average)


def payload_label(payload: Mapping[str, Any], use_average: bool = True) -> str:
    """:func:`checkpoint_label` of a checkpoint already read (:func:`load_checkpoint`)."""
    origin = payload.get("converted_from")
    if isinstance(origin, dict) and origin.get("arch") in catalog.names("arch"):
        setting = f", {origin['setting']}" if origin.get("setting") else ""
        return f"{catalog.lookup('arch', origin['arch']).info.label} (released weights{setting})"
    average = ", weight average" if use_average and payload.get(PAYLOAD_KEY) else ""
    return f"{network_name(payload.get('config', {}).get('model', {}))} (ours{average})"


__all__ = ["FROZEN_FILE_KEYS", "build_model_from_checkpoint", "checkpoint_label", "model_from_payload", "network_name", "payload_label",
           "without_frozen_files"]
