"""Memory policies by name, read from the catalog (``ppmstereo/spec/catalog.py``, kind ``policy``).

The built-ins are listed in ``ppmstereo/spec/builtins.py`` by the dotted path of their selector
class; a policy of your own registers itself from its own file with ``@register_policy`` and a
config imports that file (``imports: [my_policy.py]``; docs/architecture.md). What a selector
needs from the read-out (a valid mask, the per-slot attention mass, which state tensors are per
frame) it declares as class attributes (:class:`~ppmstereo.memory.base.FrameSelector`).

    @register_policy("lru", options=LRUOptions, summary="bank of K frames, least recently read evicted")
    class LRUSelector(BankSelector):
        @classmethod
        def from_config(cls, cfg, options: LRUOptions) -> "LRUSelector":
            return cls(cfg.k, decay=options.decay)
"""

from __future__ import annotations

from typing import Any, Callable, TypeVar

from ppmstereo.spec.catalog import Entry, NoOptions, entries, lookup, names, registrar
from ppmstereo.spec.options import option_values

T = TypeVar("T")


def register_policy(name: str, *, options: type = NoOptions, summary: str = "") -> Callable[[T], T]:
    """Class decorator: register a :class:`FrameSelector` subclass as ``model.memory.policy: name``.

    The class builds itself with ``from_config(memory_cfg, options)``; ``options`` is a
    dataclass whose fields (each with a default) are the policy's own hyperparameters, read from
    ``model.memory.options.<name>``.
    """
    add = registrar("policy", name, options=options, summary=summary)

    def wrap(cls: T) -> T:
        if not callable(getattr(cls, "from_config", None)):
            raise TypeError(f"policy {name!r}: {cls!r} has no from_config(cfg, options)")
        return add(cls)

    return wrap


def policy_names() -> tuple[str, ...]:
    """Every registered policy (``none`` first, then the order they registered in)."""
    return names("policy")


def policy_entries() -> tuple[Entry, ...]:
    return entries("policy")


def policy_entry(name: str) -> Entry:
    """The entry of ``name``, or a :class:`~ppmstereo.spec.choices.ChoiceError` naming the key."""
    return lookup("policy", name)


def selector_class(name: str) -> Any:
    """The selector class of ``name`` (its module imported now), or None for ``none``."""
    return policy_entry(name).load()


def policy_options(memory_cfg: Any) -> Any:
    """The options dataclass of ``memory_cfg.policy`` (a ``model.memory`` node), from its ``options``."""
    given = memory_cfg.get("options") if hasattr(memory_cfg, "get") else getattr(memory_cfg, "options", None)
    given = (given or {}).get(memory_cfg.policy)
    return option_values(policy_entry(memory_cfg.policy), given, f"model.memory.options.{memory_cfg.policy}")


__all__ = ["policy_entries", "policy_entry", "policy_names", "policy_options", "register_policy", "selector_class"]
