"""Older config layouts brought to today's: stored configs (:func:`migrate`) and old keys in files.

Version 1 (no ``version`` key; before 2026-12-17): ``model.memory.use_{similarity,redundancy,
weights,pe}`` flags; a false flag becomes ``none`` in the matching kind key, a true one leaves the
kind as it was; ``return_trace`` (a default for the forward pass's argument) is dropped.
Version 2 (before 2026-12-18): the policies' own keys flat in ``model.memory``; they move to
``model.memory.options.<policy>`` (:data:`MOVED_MEMORY_KEYS`), values unchanged.
Version 3 (before 2026-12-21): ``model.memory.options`` held every registered policy's options;
only the policy in use's are kept (the others were never read, and a plug-in's would name a
policy that a process without the plug-in does not know). ``model.network``, ``imports`` and the
encoders' ``options`` are new, with defaults that build the same network. Imports no torch.
"""

from __future__ import annotations

import copy
import warnings
from typing import Any

from omegaconf import DictConfig, OmegaConf

from ppmstereo.spec import choices
from ppmstereo.spec.errors import ConfigError
from ppmstereo.spec.schema import CONFIG_VERSION

#: ``model.memory.<key>`` of version 2 -> the policy whose ``options`` hold it now. A YAML file or
#: an override that still sets the old key is moved there (with a warning); a stored config too.
MOVED_MEMORY_KEYS = {
    "pick": "ppm", "use_confidence": "ppm", "similarity": "ppm", "pool_size": "ppm", "redundancy": "ppm",
    "seed": "random", "usage_ema": "rmem", "ucb_c": "rmem", "ucb_offset": "rmem",
}

#: Keys that no longer exist -> what to write instead (docs/changelog.md).
RENAMED = {
    f"model.memory.use_{key}": f"was renamed: set model.memory.{'options.ppm.' if key in MOVED_MEMORY_KEYS else ''}{key}=none "
                               f"to switch the term off (else one of "
                               f"{', '.join(v for v in kinds if v != 'none')})"
    for key, kinds in (("similarity", choices.SIMILARITIES), ("redundancy", choices.REDUNDANCIES),
                       ("weights", choices.WEIGHT_MODES), ("pe", choices.PE_KINDS))
}
RENAMED["model.memory.return_trace"] = "was removed: the picks are recorded by model(..., return_trace=True)"


def renamed_keys(delta: Any, prefix: str = "") -> list[str]:
    """The keys of ``delta`` (nested) that :data:`RENAMED` lists."""
    found = []
    if isinstance(delta, (DictConfig, dict)):
        for key, value in delta.items():
            name = f"{prefix}{key}"
            if name in RENAMED:
                found.append(name)
            found += renamed_keys(value, f"{name}.")
    return found


def current_key(key: str) -> str:
    """A dotted key in today's layout: version 2's ``model.memory.<key>`` of a policy's own option
    becomes ``model.memory.options.<policy>.<key>``; any other key is returned as it is."""
    head, _, name = key.rpartition(".")
    if head in ("model.memory", "memory") and name in MOVED_MEMORY_KEYS:
        return f"{head}.options.{MOVED_MEMORY_KEYS[name]}.{name}"
    return key


def _move_memory_keys(data: dict) -> list[str]:
    """Move version 2's flat policy keys of ``data`` (a plain nested dict, changed in place) into
    ``model.memory.options.<policy>``; returns the keys moved (``model.memory.<key>``)."""
    memory = (data.get("model") or {}).get("memory") if isinstance(data.get("model"), dict) else None
    if not isinstance(memory, dict):
        return []
    moved = [key for key in MOVED_MEMORY_KEYS if key in memory]
    if moved:
        memory["options"] = options = memory.get("options") or {}
    for key in moved:
        options.setdefault(MOVED_MEMORY_KEYS[key], {})[key] = memory.pop(key)
    return [f"model.memory.{key}" for key in moved]


def with_memory_keys_moved(delta: Any, source: str) -> Any:
    """``delta`` with version 2's flat policy keys moved (:data:`MOVED_MEMORY_KEYS`), warning once per key."""
    model = delta.get("model") if isinstance(delta, (DictConfig, dict)) else None
    memory = model.get("memory") if isinstance(model, (DictConfig, dict)) else None
    if not isinstance(memory, (DictConfig, dict)) or not any(key in memory for key in MOVED_MEMORY_KEYS):
        return delta
    data = OmegaConf.to_container(delta, resolve=False) if isinstance(delta, DictConfig) else copy.deepcopy(delta)
    for old in _move_memory_keys(data):
        warnings.warn(f"{source}: {old} is now {current_key(old)} (moved there; docs/changelog.md)",
                      FutureWarning, stacklevel=3)
    return OmegaConf.create(data)


def _keep_active_policy_options(data: dict) -> None:
    memory = (data.get("model") or {}).get("memory")
    if isinstance(memory, dict) and isinstance(memory.get("options"), dict):
        policy = memory.get("policy", "ppm")
        memory["options"] = {k: v for k, v in memory["options"].items() if k == policy}


def migrate(data: dict) -> dict:
    """A stored config (``OmegaConf.to_container`` output) of an older layout, brought to
    :data:`~ppmstereo.spec.schema.CONFIG_VERSION` (see the module's docstring); the input is not changed."""
    out = copy.deepcopy(dict(data))
    version = int(out.get("version", 1))
    if version > CONFIG_VERSION:
        raise ConfigError(f"stored config has version {version}, newer than this code's {CONFIG_VERSION}")
    if version < 2:
        memory = (out.get("model") or {}).get("memory") or {}
        for key in ("similarity", "redundancy", "weights", "pe"):
            if not memory.pop(f"use_{key}", True):
                memory[key] = "none"
        memory.pop("return_trace", None)
    if version < 3:
        _move_memory_keys(out)
    if version < 4:
        _keep_active_policy_options(out)
    out["version"] = CONFIG_VERSION
    return out


__all__ = ["MOVED_MEMORY_KEYS", "RENAMED", "current_key", "migrate", "renamed_keys", "with_memory_keys_moved"]
