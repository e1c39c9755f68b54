"""``model.*`` keys given to ``evaluate.py``, applied to the model a checkpoint rebuilds.

The evaluated model is rebuilt from the config stored in its checkpoint, so a ``model.*`` key of
the evaluation's own config would otherwise do nothing. The keys *given*, on the command line or
in the ``--config`` files (with their bases), are applied when the model they build still loads
the checkpoint's weights strictly (e.g. ``model.memory.k=3``: the paper's Table 3 varies K at
test). ``model.test_iters`` is refused (evaluation runs ``eval.iters``); keys that only shape the
initialisation or training are reported as doing nothing to loaded weights; a key whose model
does not load the weights is refused, naming it. Keys not given never count.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Mapping, Optional, Sequence

import torch
from omegaconf import DictConfig, OmegaConf
from torch import nn

from ppmstereo.config import FROZEN_FILE_KEYS, plain, with_updates
from ppmstereo.errors import UserError

#: keys (relative to ``model``) refused at evaluation, with the reason
REFUSED = {"test_iters": "evaluation uses eval.iters (e.g. eval.iters=20)"}
#: keys that shape only the initialisation (the checkpoint's weights replace what they make)
INIT_ONLY = ("memory.alpha_init", "memory.qk_init", "memory.qk_init_gain", "memory.pe_init_std",
             "memory.v_init", *(k.removeprefix("model.") for k in FROZEN_FILE_KEYS))
#: keys read by training only
TRAIN_ONLY = ("train_iters",)


def given_model_keys(config_paths: Sequence[Optional[str]], overrides: Sequence[str]) -> list[str]:
    """The ``model.*`` leaf keys (without the ``model.`` prefix) that the files or overrides set."""
    from ppmstereo.config import current_key, read_yaml_tree

    keys: list[str] = []
    for path in config_paths:
        if path is not None:
            keys += _leaves(read_yaml_tree(path).get("model") or {})
    for item in overrides:
        key = item.split("=", 1)[0].strip()
        if key.startswith("model."):
            keys.append(key[len("model."):])
    return list(dict.fromkeys(current_key(key) for key in keys))


def _leaves(node: Any, prefix: str = "") -> list[str]:
    """Dotted keys of the non-mapping values under ``node`` (an empty mapping sets nothing)."""
    if isinstance(node, (Mapping, DictConfig)):
        return [leaf for k, v in node.items() for leaf in _leaves(v, f"{prefix}{k}.")]
    return [prefix[:-1]]


def apply_model_keys(
    model: nn.Module, stored: DictConfig, cfg: DictConfig, keys: Sequence[str], checkpoint: Path,
    device: torch.device,
) -> tuple[nn.Module, dict[str, dict[str, Any]]]:
    """The model with the given ``keys`` (values from ``cfg.model``) applied over ``stored``.

    Returns:
        The model (rebuilt when a key applies, else ``model``) and ``{"model.<key>":
        {"checkpoint": old, "evaluated": new}}`` for every key applied.

    Raises:
        UserError: a refused key, or keys whose model does not load the checkpoint strictly.
    """
    from ppmstereo.checkpoint import CheckpointError, load_state_dict_strict
    from ppmstereo.networks import build_model

    changed = {}
    for key in keys:
        new, old = OmegaConf.select(cfg.model, key), OmegaConf.select(stored.model, key, default="<absent>")
        if plain(new) != plain(old):
            changed[key] = (plain(old), plain(new))
    for key in changed:
        if key in REFUSED:
            raise UserError(f"model.{key}: {REFUSED[key]}")
    for key in [k for k in changed if k in INIT_ONLY or k in TRAIN_ONLY]:
        old, new = changed.pop(key)
        what = "shapes the initialisation only" if key in INIT_ONLY else "is read by training only"
        print(f"model.{key}: {old} -> {new} does nothing to loaded weights ({what}); ignored")
    if not changed:
        return model, {}
    names = ", ".join(f"model.{k}" for k in changed)
    config = with_updates(stored, {f"model.{k}": new for k, (_, new) in changed.items()})
    rebuilt = build_model(config.model)
    try:  # the weights loaded from the checkpoint, strictly, into the model the keys build
        load_state_dict_strict(rebuilt, model.state_dict(), f"checkpoint {checkpoint}")
    except CheckpointError as exc:
        raise UserError(f"{names} cannot be applied to {checkpoint}: the model it builds does not load "
                        f"the checkpoint's weights ({str(exc).splitlines()[0]})") from None
    for key, (old, new) in changed.items():
        print(f"model.{key}: {old} -> {new}")
    return rebuilt.to(device).eval(), {f"model.{k}": {"checkpoint": o, "evaluated": n} for k, (o, n) in changed.items()}
