"""Shared fixtures; the maintainers' tools (``tools/``, outside the package) importable by name."""

import sys
from pathlib import Path

import pytest

TOOLS = str(Path(__file__).resolve().parents[1] / "tools")
if TOOLS not in sys.path:
    sys.path.insert(0, TOOLS)  # tests of the release runner and the reference makers import them


@pytest.fixture
def catalog_sandbox():
    """The catalog as it is now, restored after the test: entries a test registers do not leak."""
    from ppmstereo.spec.catalog import CATALOG

    saved = {kind: dict(entries) for kind, entries in CATALOG.items()}
    yield CATALOG
    for kind, entries in saved.items():
        CATALOG[kind].clear()
        CATALOG[kind].update(entries)
