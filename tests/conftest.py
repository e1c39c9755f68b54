"""Shared fixtures."""

import pytest


@pytest.fixture
def catalog_sandbox():
    """The catalog as it is now, restored after the test: entries a test registers do not leak."""
    from ppmstereo.spec.catalog import CATALOG

    saved = {kind: dict(entries) for kind, entries in CATALOG.items()}
    yield CATALOG
    for kind, entries in saved.items():
        CATALOG[kind].clear()
        CATALOG[kind].update(entries)
