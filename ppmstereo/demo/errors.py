"""The one error type of the demo: bad input, reported as one line (see :mod:`ppmstereo.cli`)."""

from __future__ import annotations

from ppmstereo.errors import UserError


class DemoError(UserError):
    """Input the demo cannot use: a missing or unreadable file, mismatched views, a bad option.

    The message names the path or option and what was expected; ``scripts/demo.py`` prints it as
    one line and exits with status 2, without a traceback.
    """


__all__ = ["DemoError"]
