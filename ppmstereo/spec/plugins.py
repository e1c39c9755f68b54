"""A config's ``imports:``: plug-in modules and files, resolved and imported before the check.

An entry is a module name (``mylab.policies``) or a ``.py`` file: relative to the config file that
lists it (as ``base:`` resolves), or, on the command line, to the working directory. Resolved, it is
``{"name": as given, "path": the absolute file}``. A file is imported under its own stem as module
name, its folder appended to ``sys.path`` (so that a loader worker started by ``spawn`` or
``forkserver``, which inherits ``sys.path``, unpickles the plug-in's classes by that same name).
Loading a checkpoint never imports code on its own: a stored config's ``imports`` are data.
Imports no torch (a plug-in may).
"""

from __future__ import annotations

import importlib
import importlib.util
import sys
from pathlib import Path
from typing import Any, Iterable, Mapping, Sequence

from ppmstereo.spec.errors import ConfigError


def _is_file_entry(given: str) -> bool:
    return given.endswith(".py") or "/" in given or "\\" in given


def resolve_import(given: Any, base: Path, source: str) -> dict[str, str]:
    """One ``imports:`` entry as ``{"name", "path"}``; ``base`` is the folder a relative file is
    read from. A stored entry (already a mapping with ``path``) is kept as it is."""
    if isinstance(given, Mapping) and "path" in given:
        return {"name": str(given.get("name", given["path"])), "path": str(given["path"])}
    if not isinstance(given, str) or not given.strip():
        raise ConfigError(f"{source}: imports: each entry must be a module name or a .py file, got {given!r}")
    if _is_file_entry(given):
        path = (base / given).resolve()
        if not path.is_file():
            raise ConfigError(f"{source}: imports: plug-in file not found: {given} (looked for {path})")
        return {"name": given, "path": str(path)}
    try:
        found = importlib.util.find_spec(given)
    except (ImportError, ValueError):
        found = None
    if found is None or found.origin is None:
        raise ConfigError(f"{source}: imports: no module {given!r} on the Python path (a file needs its .py)")
    return {"name": given, "path": str(Path(found.origin).resolve())}


def merged_imports(groups: Iterable[Sequence[dict[str, str]]]) -> list[dict[str, str]]:
    """The lists concatenated in order, a file that comes again dropped (the first one kept)."""
    out: list[dict[str, str]] = []
    seen: set[str] = set()
    for group in groups:
        for item in group:
            if item["path"] not in seen:
                seen.add(item["path"])
                out.append(dict(item))
    return out


def import_plugins(items: Sequence[Mapping[str, str]]) -> None:
    """Import every resolved entry (a module already imported is not imported again)."""
    for item in items:
        name, path = str(item["name"]), Path(str(item["path"]))
        if not _is_file_entry(name):
            importlib.import_module(name)
            continue
        module_name = path.stem
        folder = str(path.parent)
        if folder not in sys.path:
            sys.path.append(folder)
        module = sys.modules.get(module_name) or importlib.import_module(module_name)
        loaded = getattr(module, "__file__", None)
        if loaded is None or Path(loaded).resolve() != path:
            raise ConfigError(f"imports: plug-in {path} would be imported as module {module_name!r}, but that name "
                              f"is already {loaded or 'a built-in module'}: rename the file")


def import_hint(items: Sequence[Any]) -> str:
    """What a command must add to import a stored config's plug-ins, for an error message."""
    paths = [str(item["path"]) if isinstance(item, Mapping) else str(item) for item in items]
    return f"imports=[{','.join(paths)}]" if paths else ""


__all__ = ["import_hint", "import_plugins", "merged_imports", "resolve_import"]
