"""The package's import graph, read statically: modules, rooms, floors, arrows, arrows up, circles.

Every ``import ppmstereo...`` counts, at module level and inside functions alike (an import moved
into a function hides a cycle; it does not remove it), except under ``if TYPE_CHECKING:``. An
edge goes to the module named and, for ``from pkg import name``, to ``pkg.name`` when that is a
module. Importing ``a.b.c`` from outside ``a.b`` also runs ``a.b``'s ``__init__``: an edge to
it. A package's ``__init__`` importing its submodules is an edge to each. A module that loads
a catalog entry (``load("encoder", ...)``) has an edge to the module of every built-in entry of
that kind (``ppmstereo/spec/builtins.py``): the import happens, only later.

A *room* is a top-level subpackage or module of ``ppmstereo``; :data:`FLOORS` stacks them, and an
*arrow up* is a room's import of a room on a higher floor. ``tests/test_imports.py`` asserts no
circle and no arrow up; ``python tools/import_graph.py [--root DIR]`` prints the counts (docs/architecture.md).
"""

from __future__ import annotations

import argparse
import ast
import sys
from pathlib import Path
from typing import Optional

#: the rooms, bottom floor first: a room imports only rooms on its own floor or below
FLOORS: tuple[tuple[str, ...], ...] = (
    ("spec", "config", "choices", "errors", "hashing", "machine", "run_status", "contract"),
    ("state_dict", "weight_files", "runtime", "cli"),
    ("backbones", "encoder", "correlation", "memory", "update", "losses", "data"),
    ("model", "networks"),
    ("checkpoint", "weight_average", "model_loading", "convert"),
    ("evaluation", "training", "demo"),
)


def module_name(path: Path, root: Path) -> str:
    parts = path.relative_to(root).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def _type_checking_lines(tree: ast.Module) -> set[int]:
    lines = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.If) and "TYPE_CHECKING" in ast.unparse(node.test):
            for child in node.body:
                lines.update(range(child.lineno, (child.end_lineno or child.lineno) + 1))
    return lines


def _imports(name: str, path: Path, modules: dict[str, Path]) -> set[str]:
    tree = ast.parse(path.read_text(encoding="utf-8"))
    skip = _type_checking_lines(tree)
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]
    out = set()
    for node in ast.walk(tree):
        if getattr(node, "lineno", None) in skip:
            continue
        if isinstance(node, ast.Import):
            out.update(a.name for a in node.names if a.name.startswith("ppmstereo"))
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                anchor = package.split(".")[: len(package.split(".")) - node.level + 1]
                base = ".".join(anchor + ([base] if base else []))
            if not base.startswith("ppmstereo"):
                continue
            out.add(base)
            out.update(f"{base}.{a.name}" for a in node.names if f"{base}.{a.name}" in modules)
    return {m for m in out if m in modules and m != name}


def _with_package_inits(name: str, targets: set[str], modules: dict[str, Path]) -> set[str]:
    own = {".".join(name.split(".")[:i]) for i in range(1, name.count(".") + 1)}
    out = set(targets)
    for target in targets:
        parts = target.split(".")
        out.update(p for p in (".".join(parts[:i]) for i in range(2, len(parts))) if p in modules)
    return {m for m in out if m != name and m not in own}


def catalog_edges(package: Path) -> dict[str, set[str]]:
    """kind -> the modules of its built-in entries (none before the catalog existed)."""
    builtins = package / "spec" / "builtins.py"
    out: dict[str, set[str]] = {}
    if not builtins.is_file():
        return out
    for node in ast.walk(ast.parse(builtins.read_text())):
        if isinstance(node, ast.Call) and getattr(node.func, "id", None) == "register" and len(node.args) >= 3:
            kind, target = (a.value if isinstance(a, ast.Constant) else None for a in (node.args[0], node.args[2]))
            if isinstance(target, str):
                out.setdefault(kind, set()).add(target.partition(":")[0])
    return out


def _loads(path: Path, edges: dict[str, set[str]]) -> set[str]:
    """Modules of the catalog entries ``path`` loads: ``load("kind", ...)``,
    ``lookup("kind", ...).load()``, and the memory's ``selector_class`` (kind ``policy``)."""
    found: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
        chained = (isinstance(node, ast.Call) and isinstance(node.func, ast.Attribute) and node.func.attr == "load"
                   and isinstance(node.func.value, ast.Call))
        call = node.func.value if chained else node
        if not isinstance(call, ast.Call):
            continue
        fn = call.func.attr if isinstance(call.func, ast.Attribute) else getattr(call.func, "id", None)
        if fn in ("load", "lookup") and call.args and isinstance(call.args[0], ast.Constant):
            if fn == "load" or chained:
                found.update(edges.get(call.args[0].value, ()))
        if fn == "selector_class" and path.name != "registry.py":
            found.update(edges.get("policy", ()))
    return found


def build_graph(root: Path) -> tuple[dict[str, Path], dict[str, set[str]]]:
    """``(modules, graph)`` of the package under ``root`` (the repository): name -> file, name -> imports."""
    package = root / "ppmstereo"
    modules = {module_name(p, root): p for p in package.rglob("*.py")}
    edges = catalog_edges(package)
    graph = {name: _with_package_inits(name, _imports(name, path, modules) | (_loads(path, edges) - {name}), modules)
             for name, path in modules.items()}
    return modules, graph


def find_cycle(graph: dict[str, set[str]]) -> Optional[list[str]]:
    """One cycle as a list of nodes (first = last), or None (iterative depth-first search)."""
    state: dict[str, int] = {}
    for start in sorted(graph):
        if state.get(start):
            continue
        stack = [(start, iter(sorted(graph[start])))]
        path = [start]
        state[start] = 1
        while stack:
            node, children = stack[-1]
            child = next(children, None)
            if child is None:
                state[node] = 2
                stack.pop()
                path.pop()
            elif state.get(child) == 1:
                return path[path.index(child):] + [child]
            elif not state.get(child):
                state[child] = 1
                stack.append((child, iter(sorted(graph.get(child, ())))))
                path.append(child)
    return None


def room(module: str) -> str:
    parts = module.split(".")
    return parts[1] if len(parts) > 1 else parts[0]


def room_graph(graph: dict[str, set[str]]) -> dict[str, set[str]]:
    out: dict[str, set[str]] = {}
    for name, targets in graph.items():
        out.setdefault(room(name), set()).update(room(t) for t in targets if room(t) != room(name))
    out.pop("ppmstereo", None)
    return out


def floor_of(name: str) -> Optional[int]:
    return next((i for i, rooms in enumerate(FLOORS) if name in rooms), None)


def arrows_up(rooms: dict[str, set[str]]) -> list[tuple[str, str]]:
    """(room, room it imports) where the second is on a higher floor (or on none)."""
    return sorted((a, b) for a, targets in rooms.items() for b in targets
                  if floor_of(a) is None or floor_of(b) is None or floor_of(b) > floor_of(a))


def all_cycles_count(graph: dict[str, set[str]]) -> int:
    """How many strongly connected groups of more than one node (circles) the graph holds."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    on, stack, count, counter = set(), [], 0, [0]

    def visit(v: str) -> None:
        nonlocal count
        index[v] = low[v] = counter[0]
        counter[0] += 1
        stack.append(v)
        on.add(v)
        for w in graph.get(v, ()):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            group = []
            while True:
                w = stack.pop()
                on.discard(w)
                group.append(w)
                if w == v:
                    break
            count += len(group) > 1

    sys.setrecursionlimit(max(sys.getrecursionlimit(), 10000))
    for v in sorted(graph):
        if v not in index:
            visit(v)
    return count


def report(root: Path) -> str:
    modules, graph = build_graph(root)
    rooms = room_graph(graph)
    up = arrows_up(rooms)
    used = {f for f in (floor_of(r) for r in rooms) if f is not None}
    lines = [
        f"modules: {len(modules)}, module imports: {sum(len(t) for t in graph.values())}",
        f"rooms: {len(rooms)} on {len(used)} floors; arrows between rooms: {sum(len(t) for t in rooms.values())}",
        f"arrows up: {len(up)} {up}",
        f"circles: {all_cycles_count(graph)} among modules, {all_cycles_count(rooms)} among rooms; one: "
        f"{' -> '.join(find_cycle(graph) or []) or 'none'}",
    ]
    sizes: dict[str, tuple[int, str]] = {}
    for name, path in modules.items():
        folder = str(path.parent.relative_to(root))
        n = len(path.read_text(encoding="utf-8").splitlines())
        sizes[folder] = max(sizes.get(folder, (0, "")), (n, path.name))
    lines.append("biggest file per folder: " + ", ".join(f"{f}/{name} {n}" for f, (n, name) in sorted(sizes.items())))
    return "\n".join(lines)


def main(argv: Optional[list[str]] = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--root", default=str(Path(__file__).resolve().parents[1]), help="the repository (default: this one)")
    print(report(Path(parser.parse_args(argv).root).resolve()))


if __name__ == "__main__":
    main()
