"""The catalog: every kind of thing a config names, by name, without importing what builds it.

One table for every open choice: the network family (``model.network``), the feature and context
encoders (``model.encoder.kind``, ``model.context.kind``), the memory policies
(``model.memory.policy``), the datasets (``data.<split>[].name``) and the released architectures of
the converter (``--arch``). An entry is a name, the options dataclass of that name's own
hyperparameters (read from the ``options`` mapping beside the key, :mod:`ppmstereo.spec.options`),
a one-line summary and the object that builds it: a ``"module:attribute"`` path, imported only
when :meth:`Entry.load` is called, or the object itself (a plug-in registering with a decorator).
Kind-specific facts (a dataset's spec options, an architecture's files) are the entry's ``info``.

The built-ins are listed in :mod:`ppmstereo.spec.builtins`; a plug-in file adds its own with
:func:`registrar` (``@register_policy``, ``@register_dataset``, ... are this decorator), and a
config imports that file through its ``imports:`` list. Imports no torch.
"""

from __future__ import annotations

import dataclasses
import importlib
from dataclasses import dataclass
from typing import Any, Callable, Optional, TypeVar

from ppmstereo.spec.choices import ChoiceError

#: kind -> the config key that names it (for messages)
KINDS: dict[str, str] = {
    "network": "model.network",
    "encoder": "model.encoder.kind",
    "context": "model.context.kind",
    "policy": "model.memory.policy",
    "dataset": "data.<split>[].name",
    "arch": "--arch",
}


@dataclass(frozen=True)
class NoOptions:
    """The options of a kind that has none of its own."""


@dataclass(frozen=True)
class Entry:
    """One catalogued name.

    Attributes:
        kind: a key of :data:`KINDS`.
        name: the value the config key takes.
        target: ``"module:attribute"`` (dotted, imported on :meth:`load`), the object itself, or
            None (nothing to build, e.g. ``model.memory.policy: none``).
        options: dataclass of the name's own hyperparameters, every field with a default.
        summary: one line for tables.
        info: kind-specific facts (:class:`~ppmstereo.spec.builtins.DatasetInfo`,
            :class:`~ppmstereo.spec.builtins.ArchInfo`), or None.
    """

    kind: str
    name: str
    target: Any
    options: type = NoOptions
    summary: str = ""
    info: Any = None

    def load(self) -> Any:
        """The class or factory behind the entry (its module imported now), or None."""
        if not isinstance(self.target, str):
            return self.target
        module, _, attribute = self.target.partition(":")
        obj: Any = importlib.import_module(module)
        for part in attribute.split("."):
            obj = getattr(obj, part)
        return obj

    def origin(self) -> str:
        """Where the entry's code lives: its dotted path, or the module of a registered object."""
        if self.target is None or isinstance(self.target, str):
            return str(self.target)
        return f"{getattr(self.target, '__module__', '?')}:{getattr(self.target, '__qualname__', '?')}"


class UnknownName(ChoiceError):
    """A config names what the catalog does not hold (a plug-in not imported, or a typo)."""


#: kind -> name -> entry, in registration order
CATALOG: dict[str, dict[str, Entry]] = {kind: {} for kind in KINDS}

T = TypeVar("T")


def _check_options_type(kind: str, name: str, options: type) -> None:
    if not dataclasses.is_dataclass(options):
        raise TypeError(f"{kind} {name!r}: options must be a dataclass, got {options!r}")
    missing = [f.name for f in dataclasses.fields(options)
               if f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING]
    if missing:
        raise TypeError(f"{kind} {name!r}: options {options.__name__} fields {missing} need defaults")


def register(kind: str, name: str, target: Any, *, options: type = NoOptions, summary: str = "",
             info: Any = None) -> Entry:
    """Add ``name`` to ``kind``'s names. A name registered again by the same code (a plug-in
    module imported a second time) replaces its entry; by other code, it is an error."""
    if kind not in CATALOG:
        raise ValueError(f"unknown catalog kind {kind!r}; kinds: {', '.join(KINDS)}")
    _check_options_type(kind, name, options)
    new = Entry(kind, name, target, options, summary, info)
    old = CATALOG[kind].get(name)
    if old is not None and old.origin() != new.origin():
        raise ValueError(f"{kind} {name!r} is registered twice: by {old.origin()} and by {new.origin()}")
    CATALOG[kind][name] = new
    return new


def registrar(kind: str, name: str, *, options: type = NoOptions, summary: str = "",
              info: Any = None) -> Callable[[T], T]:
    """Decorator form of :func:`register`: the decorated class or factory is the target."""
    _check_options_type(kind, name, options)

    def wrap(obj: T) -> T:
        register(kind, name, obj, options=options, summary=summary, info=info)
        return obj

    return wrap


def names(kind: str) -> tuple[str, ...]:
    """Every name of ``kind``, in registration order."""
    return tuple(CATALOG[kind])


def entries(kind: str) -> tuple[Entry, ...]:
    return tuple(CATALOG[kind].values())


def lookup(kind: str, name: str, key: Optional[str] = None) -> Entry:
    """The entry of ``name``, or a :class:`ChoiceError` naming the config ``key`` (default: the
    kind's) and the registered names."""
    found = CATALOG[kind].get(name)
    if found is None:
        key = key or KINDS[kind]
        raise UnknownName(key, f"{key} must be one of {', '.join(CATALOG[kind])}; got {name!r}")
    return found


def load(kind: str, name: str) -> Any:
    """The class or factory registered as ``name`` (see :meth:`Entry.load`)."""
    return lookup(kind, name).load()


__all__ = ["CATALOG", "KINDS", "Entry", "NoOptions", "UnknownName", "entries", "load", "lookup", "names", "register", "registrar"]
