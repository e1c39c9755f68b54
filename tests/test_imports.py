"""The package's import graph (read by ``tools/import_graph.py``, whose docstring says what counts
as an edge) has no circle and no arrow up, and every subpackage imports on its own. No module
defines a module-level ``__getattr__``: there are no lazy re-exports left.
"""

import ast
import subprocess
import sys
from pathlib import Path

from import_graph import FLOORS, arrows_up, build_graph, find_cycle, floor_of, room_graph

ROOT = Path(__file__).resolve().parents[1]
MODULES, GRAPH = build_graph(ROOT)
_cycle = find_cycle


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


def test_no_arrow_up_and_every_room_on_a_floor():
    rooms = room_graph(GRAPH)
    assert not [r for r in rooms if floor_of(r) is None], f"rooms on no floor of FLOORS: {FLOORS}"
    assert not arrows_up(rooms)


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

