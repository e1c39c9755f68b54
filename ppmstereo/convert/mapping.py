"""The name-mapping engine: released tensor names -> our parameter names, every tensor once.

An architecture's :class:`MappingSpec` is

- ``rules``: an ordered list of :class:`Rule` ``(pattern, replacement)``. A released name is
  matched against each ``pattern`` in turn (``re.fullmatch``); the first match gives our name
  by ``match.expand(replacement)`` (``\\1``, ``\\g<name>``). A rule may carry a ``transform``
  (a function of the tensor, e.g. a reshape) and, to fuse several released tensors into one of
  ours, a ``part`` index: the parts of one target are concatenated in part order along ``dim``.
- ``unused``: an explicit list of :class:`Unused` released tensors that the release stores but
  its forward never reads, each with the reason. They are dropped, and they must be present.

:func:`convert_state_dict` maps a released state dict onto a target state dict and fails, in
one line listing the keys, when a released tensor matches no rule, a rule names a tensor our
model lacks, two released tensors land on the same target, a target is never filled, an
``unused`` entry is not in the file, or a shape differs. :func:`check_spec` runs the same checks
against a manifest on the meta device (no weights, no network), for tests.
"""

from __future__ import annotations

import re
from collections import defaultdict
from dataclasses import dataclass, field
from typing import Callable, Iterable, Mapping, Optional, Sequence, Union

import torch

from ppmstereo.checkpoint import first_line
from ppmstereo.state_dict import format_keys
from ppmstereo.convert.errors import ConversionError
from ppmstereo.convert.manifest import Manifest

Transform = Callable[[torch.Tensor], torch.Tensor]


@dataclass(frozen=True)
class Rule:
    """Released names that fully match ``pattern`` become ``match.expand(replacement)``.

    Args:
        pattern: a regular expression, matched against the whole released name.
        replacement: our name, with ``\\1`` / ``\\g<name>`` groups of the pattern.
        transform: applied to the released tensor before the shape check (e.g.
            ``lambda w: w[:, :, None]`` to lift a Conv2d kernel to a Conv3d one). It must work
            on meta tensors (no ``.item()``), so that :func:`check_spec` can run it.
        part: fuse several released tensors into one of ours: the sources of one target
            carry parts 0..n-1 and are concatenated in that order along ``dim``.
        dim: the concatenation axis of ``part``.
    """

    pattern: str
    replacement: str
    transform: Optional[Transform] = None
    part: Optional[int] = None
    dim: int = 0
    regex: re.Pattern = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        try:
            object.__setattr__(self, "regex", re.compile(self.pattern))
        except re.error as exc:
            raise ValueError(f"rule pattern {self.pattern!r} is not a valid regex: {exc}") from None
        if self.part is not None and self.part < 0:
            raise ValueError(f"rule {self.pattern!r}: part must be >= 0, got {self.part}")

    def target(self, released_name: str) -> Optional[str]:
        """Our name for ``released_name``, or None if the pattern does not match it."""
        match = self.regex.fullmatch(released_name)
        return match.expand(self.replacement) if match else None


@dataclass(frozen=True)
class Unused:
    """A released tensor that is stored but never read by the released forward."""

    name: str
    reason: str

    def __post_init__(self) -> None:
        if not self.reason.strip():
            raise ValueError(f"unused tensor {self.name!r} needs a reason")


@dataclass(frozen=True)
class MappingSpec:
    """How one released network's names become ours (see the module docstring)."""

    name: str
    rules: tuple[Rule, ...] = ()
    unused: tuple[Unused, ...] = ()

    def __post_init__(self) -> None:
        object.__setattr__(self, "rules", tuple(self.rules))
        object.__setattr__(self, "unused", tuple(self.unused))
        names = [u.name for u in self.unused]
        twice = sorted({n for n in names if names.count(n) > 1})
        if twice:
            raise ValueError(f"spec {self.name}: unused tensors listed twice {twice}")

    @property
    def unused_names(self) -> frozenset[str]:
        return frozenset(u.name for u in self.unused)

    def match(self, released_name: str) -> Optional[tuple[Rule, str]]:
        """The first rule matching ``released_name`` and our name, or None."""
        for rule in self.rules:
            target = rule.target(released_name)
            if target is not None:
                return rule, target
        return None


@dataclass(frozen=True)
class Source:
    """One released tensor feeding a target, and the rule that sent it there."""

    released: str
    rule: Rule


@dataclass(frozen=True)
class ConversionPlan:
    """Which released tensors fill which of ours, and which were dropped as unused."""

    spec: str
    targets: dict[str, tuple[Source, ...]]  # our name -> its sources, in part order
    dropped: tuple[str, ...]

    @property
    def released_to_ours(self) -> dict[str, str]:
        """``{released name: our name}`` for every mapped released tensor."""
        return {s.released: ours for ours, sources in self.targets.items() for s in sources}

    def summary(self) -> str:
        mapped = sum(len(s) for s in self.targets.values())
        return (
            f"{mapped + len(self.dropped)} released tensors: {mapped} mapped onto "
            f"{len(self.targets)} of ours, {len(self.dropped)} dropped as unused"
        )


# ---- planning (names only) ---------------------------------------------------------------------


def plan_conversion(
    released_names: Iterable[str], spec: MappingSpec, target_names: Iterable[str]
) -> ConversionPlan:
    """Assign every released name to one target (or to the unused list), checking the names.

    Raises:
        ConversionError: one line, each problem counted and its keys listed.
    """
    released = list(released_names)
    targets = list(target_names)
    target_set = set(targets)
    unused = spec.unused_names
    problems: dict[str, list[str]] = defaultdict(list)
    sources: dict[str, list[Source]] = defaultdict(list)
    for name in released:
        if name in unused:
            continue
        hit = spec.match(name)
        if hit is None:
            problems["released tensors match no rule"].append(name)
        elif hit[1] not in target_set:
            problems["rules name tensors our model lacks"].append(f"{name} -> {hit[1]}")
        else:
            sources[hit[1]].append(Source(name, hit[0]))
    released_set = set(released)
    problems["unused entries absent from the released file"] = sorted(unused - released_set)
    for ours, group in sources.items():
        problem = _group_problem(ours, group)
        if problem:
            problems[problem[0]].append(problem[1])
    problems["targets never filled"] = [t for t in targets if t not in sources]
    _raise_if_any(spec.name, problems)
    ordered = {t: tuple(sorted(sources[t], key=lambda s: s.rule.part or 0)) for t in targets}
    dropped = tuple(n for n in released if n in unused)
    return ConversionPlan(spec=spec.name, targets=ordered, dropped=dropped)


def _group_problem(ours: str, group: Sequence[Source]) -> Optional[tuple[str, str]]:
    """What is wrong with the released tensors that land on one target, if anything."""
    names = ", ".join(s.released for s in group)
    parts = [s.rule.part for s in group]
    if len(group) == 1 and parts[0] is None:
        return None
    if any(p is None for p in parts):
        return "targets filled more than once", f"{ours} <- {names}"
    if sorted(parts) != list(range(len(parts))):
        return "fused targets without parts 0..n-1", f"{ours} <- {names} (parts {sorted(parts)})"
    if len({s.rule.dim for s in group}) != 1:
        return "fused targets with different dims", f"{ours} <- {names}"
    return None


def _raise_if_any(spec_name: str, problems: Mapping[str, list[str]]) -> None:
    kinds = [f"{len(keys)} {kind} [{format_keys(keys)}]" for kind, keys in problems.items() if keys]
    if kinds:
        raise ConversionError(f"cannot convert with spec {spec_name}: " + "; ".join(kinds))


# ---- values ------------------------------------------------------------------------------------


def convert_state_dict(
    released_sd: Mapping[str, torch.Tensor],
    spec: MappingSpec,
    target_state: Mapping[str, torch.Tensor],
) -> dict[str, torch.Tensor]:
    """Map ``released_sd`` onto the names, shapes and dtypes of ``target_state``.

    Args:
        released_sd: the released tensors (names without wrapper prefixes).
        spec: the architecture's rules and unused list.
        target_state: our model's ``state_dict()`` (only names, shapes and dtypes are read).

    Returns:
        ``{our name: tensor}`` in ``target_state`` order, each cast to the target's dtype;
        ready for a strict ``load_state_dict``.

    Raises:
        ConversionError: one line listing the keys (see :func:`plan_conversion`), or the
            targets whose converted shape differs from ours.
    """
    plan = plan_conversion(released_sd, spec, target_state)
    return _fill(plan, released_sd, target_state)


def _fill(
    plan: ConversionPlan,
    released_sd: Mapping[str, torch.Tensor],
    target_state: Mapping[str, torch.Tensor],
) -> dict[str, torch.Tensor]:
    out: dict[str, torch.Tensor] = {}
    mismatched: list[str] = []
    for ours, sources in plan.targets.items():
        want = target_state[ours]
        value = _gather(plan.spec, ours, sources, released_sd)
        if tuple(value.shape) != tuple(want.shape):
            names = ", ".join(s.released for s in sources)
            mismatched.append(
                f"{ours} <- {names}: {tuple(value.shape)} vs ours {tuple(want.shape)}"
            )
            continue
        out[ours] = value.to(want.dtype).contiguous()
    _raise_if_any(plan.spec, {"shapes differ": mismatched})
    return out


def _gather(
    spec_name: str, ours: str, sources: Sequence[Source], released_sd: Mapping[str, torch.Tensor]
) -> torch.Tensor:
    """The transformed released tensor(s) of one target, concatenated if fused."""
    values = []
    for source in sources:
        tensor = released_sd[source.released]
        if source.rule.transform is not None:
            try:
                tensor = source.rule.transform(tensor)
            except Exception as exc:
                raise ConversionError(
                    f"cannot convert with spec {spec_name}: transform of rule "
                    f"{source.rule.pattern!r} failed on {source.released} {tuple(tensor.shape)} "
                    f"-> {ours}: {first_line(exc)}"
                ) from exc
        values.append(tensor)
    if len(values) == 1:
        return values[0]
    try:
        return torch.cat(values, dim=sources[0].rule.dim)
    except RuntimeError as exc:
        shapes = ", ".join(f"{s.released} {tuple(v.shape)}" for s, v in zip(sources, values))
        raise ConversionError(
            f"cannot convert with spec {spec_name}: cannot fuse {shapes} into {ours}: "
            f"{first_line(exc)}"
        ) from exc


# ---- checking a spec without weights -----------------------------------------------------------

ShapeLike = Union[Sequence[int], torch.Size, torch.Tensor]


def check_spec(
    manifest: Manifest, spec: MappingSpec, target_shapes: Mapping[str, ShapeLike]
) -> ConversionPlan:
    """Run every check of :func:`convert_state_dict` on shapes alone (meta tensors).

    Args:
        manifest: the released network's tensors.
        spec: the name map to check.
        target_shapes: our names and shapes, as ``{name: shape}`` or a state dict (e.g. of a
            model built on the meta device).

    Returns:
        The plan (which released tensor goes where), if every check passes.
    """
    released = {t.name: torch.empty(t.shape, device="meta") for t in manifest.tensors}
    targets = {name: _meta_like(value) for name, value in target_shapes.items()}
    plan = plan_conversion(released, spec, targets)
    _fill(plan, released, targets)
    return plan


def _meta_like(value: ShapeLike) -> torch.Tensor:
    if isinstance(value, torch.Tensor):
        return torch.empty(value.shape, dtype=value.dtype, device="meta")
    return torch.empty(tuple(value), device="meta")


__all__ = [
    "ConversionPlan",
    "MappingSpec",
    "Rule",
    "Source",
    "Transform",
    "Unused",
    "check_spec",
    "convert_state_dict",
    "plan_conversion",
]
