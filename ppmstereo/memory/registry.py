"""Memory policies by name: ``@register_policy`` on a selector class is the one place a policy is added.

Each entry holds the selector class, its options (a small dataclass of the policy's own
hyperparameters, read from ``model.memory.options.<policy>``) and one line for the tables. The
config's choices check (:func:`check_policy`), the builder (``ppmstereo.memory.build_memory``)
and ``scripts/gpu_check.py`` read this table; what a selector needs from the read-out (a
valid mask, the per-slot attention mass, which state tensors are per frame) it declares as class
attributes (:class:`~ppmstereo.memory.base.FrameSelector`). docs/architecture.md adds a policy.

    @register_policy("lru", options=LRUOptions, summary="bank of K frames, least recently read evicted")
    class LRUSelector(BankSelector):
        @classmethod
        def from_config(cls, cfg, options: LRUOptions) -> "LRUSelector":
            return cls(cfg.k, decay=options.decay)
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any, Callable, Mapping, Optional, TypeVar

from ppmstereo.choices import ChoiceError


@dataclass(frozen=True)
class NoOptions:
    """The options of a policy that has none."""


@dataclass(frozen=True)
class PolicyEntry:
    """One registered policy: ``selector`` is None only for ``none`` (no read-out)."""

    name: str
    selector: Optional[type]
    options: type
    summary: str


#: policy name -> its entry, in registration order (the built-ins register when
#: ``ppmstereo.memory`` is imported)
POLICY_REGISTRY: dict[str, PolicyEntry] = {}

T = TypeVar("T")


def register_policy(name: str, *, options: type = NoOptions, summary: str = "") -> Callable[[T], T]:
    """Class decorator: register a :class:`FrameSelector` subclass as ``model.memory.policy: name``.

    The class builds itself with ``from_config(memory_cfg, options)``; ``options`` is a
    dataclass whose fields (each with a default) are the policy's own hyperparameters.
    """
    if not dataclasses.is_dataclass(options):
        raise TypeError(f"policy {name!r}: options must be a dataclass, got {options!r}")
    missing = [f.name for f in dataclasses.fields(options)
               if f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING]
    if missing:
        raise TypeError(f"policy {name!r}: options {options.__name__} fields {missing} need defaults")

    def wrap(cls: T) -> T:
        if name in POLICY_REGISTRY:
            raise ValueError(f"memory policy {name!r} is registered twice")
        if cls is not None and not callable(getattr(cls, "from_config", None)):
            raise TypeError(f"policy {name!r}: {cls!r} has no from_config(cfg, options)")
        POLICY_REGISTRY[name] = PolicyEntry(name, cls, options, summary)
        return cls

    return wrap


def policy_names() -> tuple[str, ...]:
    """Every registered policy (``none`` first, then the order they registered in)."""
    return tuple(POLICY_REGISTRY)


def policy_entry(name: str) -> PolicyEntry:
    """The entry of ``name``, or a :class:`ChoiceError` naming the key and the registered names."""
    if name not in POLICY_REGISTRY:
        raise ChoiceError("model.memory.policy",
                          f"model.memory.policy must be one of {', '.join(POLICY_REGISTRY)}; got {name!r}")
    return POLICY_REGISTRY[name]


def _given(memory_cfg: Any) -> Mapping[str, Any]:
    options = memory_cfg.get("options") if hasattr(memory_cfg, "get") else getattr(memory_cfg, "options", None)
    return options or {}


def option_values(policy: str, given: Optional[Mapping[str, Any]]) -> Any:
    """``given`` (``model.memory.options.<policy>``) checked against the policy's options dataclass.

    Returns the dataclass instance (defaults where a field is not given). An unknown field, or a
    value whose type does not match the field's default, raises :class:`ChoiceError` naming the key.
    """
    entry = policy_entry(policy)
    fields = {f.name: f for f in dataclasses.fields(entry.options)}
    values: dict[str, Any] = {}
    for key, value in dict(given or {}).items():
        full = f"model.memory.options.{policy}.{key}"
        if key not in fields:
            known = ", ".join(fields) or "none"
            raise ChoiceError(full, f"{full} is not an option of policy {policy!r} (its options: {known})")
        default = fields[key].default
        if not _same_kind(default, value):
            raise ChoiceError(full, f"{full} must be a {type(default).__name__} like its default {default!r}; "
                                    f"got {value!r}")
        values[key] = float(value) if isinstance(default, float) else value
    return entry.options(**values)


def _same_kind(default: Any, value: Any) -> bool:
    """``value`` fits a field whose default is ``default`` (an int is a float; a bool is neither)."""
    if isinstance(default, bool) or isinstance(value, bool):
        return isinstance(default, bool) and isinstance(value, bool)
    if isinstance(default, float):
        return isinstance(value, (int, float))
    if isinstance(default, (int, str)):
        return isinstance(value, type(default))
    return True


def policy_options(memory_cfg: Any) -> Any:
    """The options of ``memory_cfg.policy`` (a ``model.memory`` node), checked."""
    return option_values(memory_cfg.policy, _given(memory_cfg).get(memory_cfg.policy))


def check_policy(memory_cfg: Any) -> None:
    """The policy is registered and every ``model.memory.options`` entry names a registered policy
    whose options it matches (raises :class:`ChoiceError` naming the key)."""
    policy_entry(memory_cfg.policy)
    for name, given in _given(memory_cfg).items():
        if name not in POLICY_REGISTRY:
            key = f"model.memory.options.{name}"
            raise ChoiceError(key, f"{key}: no memory policy {name!r} (registered: {', '.join(POLICY_REGISTRY)})")
        option_values(name, given)


register_policy("none", summary="no read-out: F_agg = F_cost")(None)


def filled_options(given: Optional[Mapping[str, Any]] = None) -> dict[str, dict[str, Any]]:
    """``model.memory.options`` as stored: every registered policy that has options, its given
    values (checked, typed as the fields) over its defaults, in registration order."""
    given = dict(given or {})
    return {name: dataclasses.asdict(option_values(name, given.get(name))) for name, entry in POLICY_REGISTRY.items()
            if dataclasses.fields(entry.options)}


__all__ = ["NoOptions", "POLICY_REGISTRY", "PolicyEntry", "check_policy", "filled_options", "option_values",
           "policy_entry", "policy_names", "policy_options", "register_policy"]
