"""Shared command-line plumbing for ``train.py`` and ``evaluate.py``.

User errors (a missing file, a bad config key, mismatched inputs) end with one line on stderr
and exit code 2, without a traceback; anything else is a bug and keeps its traceback.
"""

from __future__ import annotations

import argparse
import sys
from typing import Callable, Optional, Sequence

from omegaconf import DictConfig

from ppmstereo.config import ConfigError, load_config
from ppmstereo.errors import UserError  # noqa: F401 - re-exported: older code imports it from here


USER_ERRORS: tuple[type[BaseException], ...] = (UserError, ConfigError, FileNotFoundError)


def parse_config(
    argv: Optional[Sequence[str]],
    default_config: Optional[str],
    description: str,
    add_options: Optional[Callable[[argparse.ArgumentParser], None]] = None,
) -> tuple[DictConfig, list[str]] | tuple[DictConfig, list[str], argparse.Namespace]:
    """Parse ``[--config FILE] [key=value ...]`` into a resolved config.

    Args:
        add_options: adds a script's own options to the parser; their values are then returned
            as a third item (the parsed namespace).

    Returns:
        The resolved config and the list of overrides (for the run's paper trail).
    """
    parser = argparse.ArgumentParser(description=description)
    parser.add_argument("--config", default=default_config, help="YAML config (default: %(default)s)")
    parser.add_argument("overrides", nargs="*", help="key=value config overrides")
    if add_options is not None:
        add_options(parser)
    args = parser.parse_args(argv)
    cfg = load_config(args.config, args.overrides)
    return (cfg, list(args.overrides)) if add_options is None else (cfg, list(args.overrides), args)


def run_cli(main: Callable[[], object]) -> None:
    """Call ``main()`` and turn user errors into a one-line message and exit code 2."""
    try:
        main()
    except USER_ERRORS as exc:
        message = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        print(f"error: {message}", file=sys.stderr)
        sys.exit(2)
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        sys.exit(130)
