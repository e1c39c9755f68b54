"""The error a user can fix: a missing file, a bad option, mismatched inputs.

Library modules raise it (or a subclass) with a message that names the path, key or shape and
what was expected; the entry points (``train.py``, ``evaluate.py``, the scripts) print it as one
line on stderr and exit with status 2, without a traceback. Anything else is a bug and keeps its
traceback. This module imports nothing of ppmstereo, so every module can use it.
"""


class UserError(RuntimeError):
    """An error caused by the user's input, reported as one line without a traceback."""


__all__ = ["UserError"]
