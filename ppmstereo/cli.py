"""Shared command-line plumbing for ``train.py`` and ``evaluate.py``.

User errors (a missing file, a bad config key, mismatched inputs) end with their message on
stderr (first line ``error: ...``) and exit code 2, without a traceback; anything else is a bug and keeps its traceback.
"""

from __future__ import annotations

import argparse
import sys
from typing import Callable, Optional, Sequence

from omegaconf import DictConfig

from ppmstereo.config import ConfigError, load_config
from ppmstereo.errors import UserError


USER_ERRORS: tuple[type[BaseException], ...] = (UserError, ConfigError, FileNotFoundError)


def parse_config(
    argv: Optional[Sequence[str]],
    default_config: Optional[str],
    description: str,
    add_options: Optional[Callable[[argparse.ArgumentParser], None]] = None,
) -> tuple[DictConfig, list[str]] | tuple[DictConfig, list[str], argparse.Namespace]:
    """Parse ``[--config FILE ...] [key=value ...]`` into a resolved config.

    ``--config`` may be repeated: the files merge in order, a later one overriding an earlier one
    (a recipe, then an ablation delta). Given at all, it replaces the script's default config.

    Args:
        add_options: adds a script's own options to the parser; their values are then returned
            as a third item (the parsed namespace).

    Returns:
        The resolved config and the list of overrides (for the run's paper trail).
    """
    parser = argparse.ArgumentParser(description=description)
    parser.add_argument("--config", action="append", default=None, metavar="FILE",
                        help="YAML config; repeat to merge several in order, later ones overriding "
                             f"earlier ones (default: {default_config})")
    parser.add_argument("overrides", nargs="*", help="key=value config overrides")
    if add_options is not None:
        add_options(parser)
    args = parser.parse_args(argv)
    args.config = args.config or ([default_config] if default_config is not None else [])
    cfg = load_config(args.config, args.overrides)
    return (cfg, list(args.overrides)) if add_options is None else (cfg, list(args.overrides), args)


def run_cli(main: Callable[[], object]) -> None:
    """Call ``main()`` and turn user errors into a one-line message and exit code 2."""
    try:
        main()
    except USER_ERRORS as exc:
        # the whole message: a missing dataset's says which tree the loader expected
        message = str(exc).strip() or type(exc).__name__
        print(f"error: {message}", file=sys.stderr)
        sys.exit(2)
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        sys.exit(130)
