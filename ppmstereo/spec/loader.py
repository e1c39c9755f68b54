"""The YAML/CLI loader: schema defaults <- files (with their ``base`` files) <- ``key=value`` overrides.

A file may list other files under the top-level key ``base`` (paths relative to the including
file), merged first, in order, and plug-ins under ``imports`` (:mod:`ppmstereo.spec.plugins`):
the ``imports`` of the ``base`` chain, the files and the command line are concatenated in that
order, without duplicates, and imported before anything is checked. Then the config is checked
once, against the closed choices (:mod:`ppmstereo.spec.choices`) and the catalog
(:mod:`ppmstereo.spec.options`), and the builders trust it. Unknown keys anywhere raise a
:class:`ConfigError` that names them. Imports no torch.
"""

from __future__ import annotations

import copy
import re
from pathlib import Path
from typing import Any, Optional, Sequence, Union

from omegaconf import DictConfig, OmegaConf
from omegaconf.errors import OmegaConfBaseException

from ppmstereo.spec import choices
from ppmstereo.spec.catalog import UnknownName
from ppmstereo.spec.errors import ConfigError
from ppmstereo.spec.migrate import RENAMED, migrate, renamed_keys, with_memory_keys_moved
from ppmstereo.spec.options import check_catalog
from ppmstereo.spec.plugins import import_hint, import_plugins, merged_imports, resolve_import
from ppmstereo.spec.schema import Config


def _read_yaml(path: Path, seen: tuple[Path, ...], imports: Optional[list] = None) -> DictConfig:
    """Read ``path`` with its ``base`` files merged underneath (depth first, in order); the
    ``imports`` of the chain, resolved, are appended to ``imports`` in the same order."""
    path = path.resolve()
    if path in seen:
        chain = " -> ".join(str(p) for p in (*seen, path))
        raise ConfigError(f"config include cycle: {chain}")
    if not path.is_file():
        raise ConfigError(f"config file not found: {path}")
    try:
        node = OmegaConf.load(path)
    except Exception as exc:  # yaml syntax errors
        raise ConfigError(f"cannot parse config file {path}: {exc}") from exc
    if not isinstance(node, DictConfig):
        raise ConfigError(f"config file {path} must hold a mapping, got {type(node).__name__}")
    bases = node.pop("base", [])
    if isinstance(bases, str):
        bases = [bases]
    merged = OmegaConf.create({})
    for base in bases:
        merged = OmegaConf.merge(merged, _read_yaml(path.parent / str(base), (*seen, path), imports))
    if imports is not None:  # resolved only when collected (read_yaml_tree only wants the keys)
        imports += _pop_imports(node, path.parent, str(path))
    else:
        node.pop("imports", None)
    return OmegaConf.merge(merged, node)


def _pop_imports(node: DictConfig, base: Path, source: str) -> list[dict[str, str]]:
    """Remove ``imports`` from ``node``; return its entries resolved against ``base``."""
    given = node.pop("imports", None)
    if given is None:
        return []
    given = OmegaConf.to_container(given, resolve=True) if OmegaConf.is_config(given) else given
    items = given if isinstance(given, list) else [given]
    return [resolve_import(item, base, source) for item in items]


def plain(value: Any) -> Any:
    """A config value as plain Python (a node as dicts and lists, interpolations resolved)."""
    return OmegaConf.to_container(value, resolve=True) if OmegaConf.is_config(value) else value


def with_updates(cfg: DictConfig, updates: dict[str, Any]) -> DictConfig:
    """A read-only copy of ``cfg`` with dotted keys replaced (``cfg`` itself is untouched)."""
    new = copy.deepcopy(cfg)
    OmegaConf.set_readonly(new, False)
    for key, value in updates.items():
        OmegaConf.update(new, key, value, merge=False)
    OmegaConf.set_readonly(new, True)
    return new


def read_yaml_tree(path: str) -> DictConfig:
    """A config file with its ``base`` files merged underneath, before the schema: what the
    files themselves set (e.g. which ``model.*`` keys an evaluation config gives)."""
    return _read_yaml(Path(path), ())


def _merge_checked(schema: DictConfig, delta: Any, source: str) -> DictConfig:
    delta = with_memory_keys_moved(delta, source)
    renamed = renamed_keys(delta)
    if renamed:
        raise ConfigError(f"{source}: {renamed[0]} {RENAMED[renamed[0]]}")
    try:
        return OmegaConf.merge(schema, delta)
    except OmegaConfBaseException as exc:
        key = getattr(exc, "full_key", None) or ""
        first_line = str(exc.msg).splitlines()[0]
        raise ConfigError(f"{source}: invalid config key or value {key!r}: {first_line}") from None


def _command_line(overrides: Sequence[str]) -> tuple[Optional[DictConfig], list[dict[str, str]]]:
    """The overrides as a delta without ``imports``, and their ``imports`` (relative to the cwd;
    several ``imports=`` add up, in order)."""
    bad = [o for o in overrides if "=" not in o]
    if bad:
        raise ConfigError(f"overrides must look like key=value, got {bad}")
    is_import = [o.split("=", 1)[0].strip() == "imports" for o in overrides]
    rest = [o for o, imp in zip(overrides, is_import) if not imp]
    try:
        imports = [OmegaConf.from_dotlist([o]) for o, imp in zip(overrides, is_import) if imp]
        delta = OmegaConf.from_dotlist(rest) if rest else None
    except OmegaConfBaseException as exc:
        raise ConfigError(f"cannot parse overrides {list(overrides)}: {exc}") from None
    return delta, [item for node in imports for item in _pop_imports(node, Path.cwd(), "command line")]


def load_config(path: Union[None, str, Sequence[str]] = None, overrides: Sequence[str] = ()) -> DictConfig:
    """Build the resolved config: schema defaults <- YAML file(s) (with bases) <- ``overrides``.

    Args:
        path: a YAML file under ``configs/`` (or anywhere), or several merged in order (a later
            file overrides an earlier one: a recipe, then an ablation delta); ``None`` uses the
            defaults alone.
        overrides: ``key=value`` strings, e.g. ``("train.steps=10", "model.memory.k=3")``;
            ``imports=[file.py]`` adds plug-ins.

    Raises:
        ConfigError: on a missing file or plug-in, an include cycle, an unknown key or name, or a
            value of the wrong type; the message names the file or key.
    """
    cfg = OmegaConf.structured(Config)
    paths = [] if path is None else [path] if isinstance(path, (str, Path)) else list(path)
    groups: list[list[dict[str, str]]] = []
    for one in paths:
        groups.append([])
        cfg = _merge_checked(cfg, _read_yaml(Path(one), (), groups[-1]), str(one))
    delta, cli_imports = _command_line(overrides)
    imports = merged_imports([*groups, cli_imports])
    import_plugins(imports)  # before any check: a plug-in's names are the catalog's from here on
    if delta is not None:
        cfg = _merge_checked(cfg, delta, "command line")
    cfg.imports = imports
    OmegaConf.resolve(cfg)
    _check(cfg, " + ".join(str(one) for one in paths) or "defaults", overrides)
    OmegaConf.set_readonly(cfg, True)
    return cfg


def _blame(key: str, files: str, overrides: Sequence[str]) -> str:
    """``command line`` when an override set ``key`` (or a node above or below it), else ``files``."""
    given = {o.split("=", 1)[0].strip() for o in overrides}
    head = re.sub(r"\[\d+\]", "", key).split(".")
    from_command_line = (any(".".join(head[:n]) in given for n in range(1, len(head) + 1)) or key in given
                         or any(g.startswith(key + ".") for g in given))
    return "command line" if from_command_line else files


def _check(cfg: DictConfig, files: str, overrides: Sequence[str] = (), hint: str = "") -> None:
    """The one check of a merged config; the options of the kinds in use are written into it."""
    try:
        choices.check_choices(cfg)
        stored = check_catalog(cfg)
    except choices.ChoiceError as exc:
        extra = hint if isinstance(exc, UnknownName) else ""
        raise ConfigError(f"{_blame(exc.key, files, overrides)}: {exc}{extra}") from None
    for node, options in stored.items():
        OmegaConf.select(cfg, node).options = options


def config_from_dict(data: dict) -> DictConfig:
    """Rebuild a resolved config from ``OmegaConf.to_container`` output (e.g. a checkpoint),
    migrated from an older layout first (:func:`~ppmstereo.spec.migrate.migrate`). Its
    ``imports`` are not imported: a name only a plug-in registers is an error that says which
    ``imports=...`` to add."""
    cfg = _merge_checked(OmegaConf.structured(Config), OmegaConf.create(migrate(data)), "stored config")
    plugins = import_hint(plain(cfg.imports))
    hint = f" (registered by a plug-in of the run that wrote it: add {plugins} to the command)" if plugins else ""
    _check(cfg, "stored config", hint=hint)
    return cfg


def to_yaml(cfg: DictConfig) -> str:
    return OmegaConf.to_yaml(cfg)


__all__ = ["ConfigError", "config_from_dict", "load_config", "plain", "read_yaml_tree", "to_yaml", "with_updates"]
