"""The catalog check of a config: every catalogued name registered, every option of the right type.

Four config nodes are keyed by a catalog kind (:data:`KIND_KEYS`): ``model`` by ``network``,
``model.encoder`` and ``model.context`` by ``kind``, ``model.memory`` by ``policy``. Each has an
``options`` mapping beside the key, holding options by name (``model.memory.options.rmem.ucb_c``).
:func:`check_catalog` checks them all, and the datasets of ``data.{train,val,test}``, and returns
what a resolved config stores: the options of the names in use, defaults filled in. Imports no torch.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any, Mapping, Optional

from omegaconf import OmegaConf

from ppmstereo.spec.catalog import Entry, lookup
from ppmstereo.spec.choices import ChoiceError


@dataclass(frozen=True)
class KindKey:
    """A config node whose ``field`` names an entry of catalog ``kind``; options at ``node.options``."""

    kind: str
    node: str
    field: str

    @property
    def key(self) -> str:
        return f"{self.node}.{self.field}"


KIND_KEYS = (
    KindKey("network", "model", "network"),
    KindKey("encoder", "model.encoder", "kind"),
    KindKey("context", "model.context", "kind"),
    KindKey("policy", "model.memory", "policy"),
)
DATA_SPLITS = ("train", "val", "test")


def _same_kind(default: Any, value: Any) -> bool:
    """``value`` fits a field whose default is ``default`` (an int is a float; a bool is neither)."""
    if isinstance(default, bool) or isinstance(value, bool):
        return isinstance(default, bool) and isinstance(value, bool)
    if isinstance(default, float):
        return isinstance(value, (int, float))
    if isinstance(default, (int, str)):
        return isinstance(value, type(default))
    return True


def option_values(entry: Entry, given: Optional[Mapping[str, Any]], prefix: str) -> Any:
    """``given`` (the mapping at ``prefix``) checked against ``entry.options``: the dataclass
    instance, defaults where a field is not given. An unknown field, or a value whose type does not
    match its default's (a bool for an int or float included), is a :class:`ChoiceError` naming the key."""
    fields = {f.name: f for f in dataclasses.fields(entry.options)}
    values: dict[str, Any] = {}
    for key, value in dict(given or {}).items():
        full = f"{prefix}.{key}"
        if key not in fields:
            known = ", ".join(fields) or "none"
            raise ChoiceError(full, f"{full} is not an option of {entry.kind} {entry.name!r} (its options: {known})")
        default = fields[key].default
        if default is not dataclasses.MISSING and not _same_kind(default, value):
            raise ChoiceError(full, f"{full} must be a {type(default).__name__} like its default {default!r}; "
                                    f"got {value!r}")
        values[key] = float(value) if isinstance(default, float) else value
    return entry.options(**values)


def kind_options(cfg: Any, spec: KindKey) -> dict[str, dict[str, Any]]:
    """Check ``spec``'s name and every name under its ``options``; return the stored options:
    ``{name in use: its values}``, or nothing when that name has no options."""
    node = OmegaConf.select(cfg, spec.node)
    active = lookup(spec.kind, node[spec.field], spec.key)
    given = dict(node.get("options") or {})
    for name, values in given.items():  # a name not in use is checked too: a typo is found now
        prefix = f"{spec.node}.options.{name}"
        option_values(lookup(spec.kind, name, prefix), values, prefix)
    filled = option_values(active, given.get(active.name), f"{spec.node}.options.{active.name}")
    return {active.name: dataclasses.asdict(filled)} if dataclasses.fields(active.options) else {}


def check_datasets(cfg: Any) -> None:
    """Every ``data.<split>[i].name`` is a registered dataset that reads the spec options it sets."""
    from ppmstereo.spec.builtins import SPEC_OPTIONS, spec_options
    from ppmstereo.spec.schema import DatasetSpec

    default = DatasetSpec()
    for split in DATA_SPLITS:
        for i, spec in enumerate(cfg["data"][split] or []):
            key = f"data.{split}[{i}]"
            entry = lookup("dataset", spec["name"], f"{key}.name")
            reads = spec_options(entry)
            for option in SPEC_OPTIONS:
                value = spec.get(option, getattr(default, option))
                value = OmegaConf.to_container(value) if OmegaConf.is_config(value) else value
                if option not in reads and value != getattr(default, option):
                    raise ChoiceError(f"{key}.{option}", f"{key}.{option}={value!r} is not an option of "
                                                          f"{spec['name']!r} (it reads {', '.join(reads) or 'none of them'})")


def check_catalog(cfg: Any) -> dict[str, dict[str, dict[str, Any]]]:
    """The catalog check of a merged config (a mapping); returns ``{node: stored options}`` for
    each of :data:`KIND_KEYS`. Raises :class:`ChoiceError` naming the first key at fault."""
    stored = {spec.node: kind_options(cfg, spec) for spec in KIND_KEYS}
    check_datasets(cfg)
    return stored


__all__ = ["DATA_SPLITS", "KIND_KEYS", "KindKey", "check_catalog", "check_datasets", "kind_options", "option_values"]
