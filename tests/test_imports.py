"""The package's import graph has no cycle, and every subpackage imports on its own.

The static graph counts every ``import ppmstereo...`` / ``from ppmstereo... import`` of a module,
at module level and inside functions alike (an import moved into a function hides a cycle; it does
not remove it), except under ``if TYPE_CHECKING:`` (annotations only). No module defines a
module-level ``__getattr__``: there are no lazy re-exports left. An edge goes to the module named and, for
``from pkg import name``, to ``pkg.name`` when that is a module. A package's own ``__init__``
importing its submodules is an edge to each of them; a module's import of its own package's
siblings is not an edge to that package (its ``__init__`` ran before it). An import of ``a.b.c``
from elsewhere is also an edge to the packages ``a.b`` above it (their ``__init__`` runs first), and a module that loads a catalog entry (``load("encoder", ...)``) has an edge to the
module of every built-in entry of that kind (``ppmstereo/spec/builtins.py``).
"""

import ast
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PKG = ROOT / "ppmstereo"


def _module_name(path: Path) -> str:
    parts = path.relative_to(ROOT).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


MODULES = {_module_name(p): p for p in PKG.rglob("*.py")}


def _type_checking_lines(tree: ast.Module) -> set[int]:
    """Lines under ``if TYPE_CHECKING:``."""
    lines = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.If) and "TYPE_CHECKING" in ast.unparse(node.test):
            for child in node.body:
                lines.update(range(child.lineno, (child.end_lineno or child.lineno) + 1))
    return lines


def _imports(name: str, path: Path) -> set[str]:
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
            out.update(f"{base}.{a.name}" for a in node.names if f"{base}.{a.name}" in MODULES)
    return {m for m in out if m in MODULES and m != name}


def _with_package_inits(name: str, targets: set[str]) -> set[str]:
    """Importing ``a.b.c`` runs ``a/__init__`` and ``a.b/__init__`` first: an edge to each package
    above a target, but the importer's own (they ran before it)."""
    own = {".".join(name.split(".")[:i]) for i in range(1, name.count(".") + 1)}
    out = set(targets)
    for target in targets:
        parts = target.split(".")
        out.update(p for p in (".".join(parts[:i]) for i in range(2, len(parts))) if p in MODULES and p not in own)
    return {m for m in out if m != name and m not in own}


def _catalog_edges() -> dict[str, set[str]]:
    """kind -> the modules of its built-in entries' dotted paths (``ppmstereo/spec/builtins.py``):
    a module that loads an entry of that kind (``load("kind", ...)``) imports one of them."""
    tree = ast.parse((PKG / "spec" / "builtins.py").read_text())
    out: dict[str, set[str]] = {}
    for node in ast.walk(tree):
        if isinstance(node, ast.Call) and getattr(node.func, "id", None) == "register" and len(node.args) >= 3:
            kind, target = (a.value if isinstance(a, ast.Constant) else None for a in (node.args[0], node.args[2]))
            if isinstance(target, str):
                out.setdefault(kind, set()).add(target.partition(":")[0])
    return out


CATALOG_EDGES = _catalog_edges()


def _loads(path: Path) -> set[str]:
    """Modules the catalog entries that ``path`` loads live in: calls ``load("kind", ...)`` or
    ``lookup("kind", ...).load()``, and the memory's ``selector_class`` (kind ``policy``)."""
    tree = ast.parse(path.read_text(encoding="utf-8"))
    found = set()
    for node in ast.walk(tree):
        call = node.func.value if (isinstance(node, ast.Call) and isinstance(node.func, ast.Attribute)
                                   and node.func.attr == "load" and isinstance(node.func.value, ast.Call)) else node
        if not isinstance(call, ast.Call):
            continue
        fn = call.func.attr if isinstance(call.func, ast.Attribute) else getattr(call.func, "id", None)
        if fn in ("load", "lookup") and call.args and isinstance(call.args[0], ast.Constant):
            if fn == "load" or call is not node:
                found.update(CATALOG_EDGES.get(call.args[0].value, ()))
        if fn == "selector_class" and path.name != "registry.py":
            found.update(CATALOG_EDGES["policy"])
    return found


GRAPH = {name: _with_package_inits(name, _imports(name, path) | (_loads(path) - {name}))
         for name, path in MODULES.items()}


def _cycle(graph: dict[str, set[str]]):
    """One cycle as a list of modules, or None (iterative depth-first search)."""
    state = {}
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
                stack.append((child, iter(sorted(graph[child]))))
                path.append(child)
    return None


def test_the_graph_is_read():
    assert len(GRAPH) > 60
    assert "ppmstereo.networks" in GRAPH["ppmstereo.model_loading"]
    assert "ppmstereo.state_dict" in GRAPH["ppmstereo.backbones.convnext_v2"]
    assert "ppmstereo.model" in GRAPH["ppmstereo.networks"]  # through the catalog's network entry
    assert "ppmstereo.encoder.vda_fpn" in GRAPH["ppmstereo.model"]  # and its encoder entries
    assert "ppmstereo.memory" in GRAPH["ppmstereo.model"]  # the package whose module it names


def test_no_import_cycle():
    cycle = _cycle(GRAPH)
    assert cycle is None, "import cycle: " + " -> ".join(cycle)


def test_the_cycle_finder_finds_one():
    assert _cycle({"a": {"b"}, "b": {"c"}, "c": {"a"}}) == ["a", "b", "c", "a"]
    assert _cycle({"a": {"b"}, "b": set()}) is None


SUBPACKAGES = sorted(n for n, p in MODULES.items() if p.name == "__init__.py") + [
    "ppmstereo.checkpoint", "ppmstereo.model_loading", "ppmstereo.model", "ppmstereo.networks", "ppmstereo.config",
]


def test_each_subpackage_imports_in_a_fresh_interpreter():
    procs = {
        name: subprocess.Popen([sys.executable, "-c", f"import {name}"], cwd=ROOT, stderr=subprocess.PIPE, text=True)
        for name in SUBPACKAGES
    }
    failed = {}
    for name, proc in procs.items():
        _, err = proc.communicate(timeout=300)
        if proc.returncode:
            failed[name] = err.strip().splitlines()[-1]
    assert not failed, failed


def test_no_module_re_exports_lazily():
    found = [name for name, path in MODULES.items()
             if any(isinstance(n, ast.FunctionDef) and n.name == "__getattr__" for n in ast.parse(path.read_text()).body)]
    assert not found, found

