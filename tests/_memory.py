"""A ``model.memory`` node for the memory tests: keyword arguments by key, a policy's own ones
(``similarity``, ``ucb_c``, ...) routed to ``options.<policy>`` as the config layout keeps them."""

from __future__ import annotations

from typing import Any

from omegaconf import DictConfig, OmegaConf

from ppmstereo.config import MOVED_MEMORY_KEYS, MemoryConfig


def memory_node(policy: str = "ppm", **kw: Any) -> DictConfig:
    options: dict[str, dict[str, Any]] = {}
    for key in [k for k in kw if k in MOVED_MEMORY_KEYS]:
        options.setdefault(MOVED_MEMORY_KEYS[key], {})[key] = kw.pop(key)
    return OmegaConf.structured(MemoryConfig(policy=policy, options=options, **kw))
