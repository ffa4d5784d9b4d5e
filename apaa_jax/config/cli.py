"""What the command lines (``train``, ``evaluate``, ``render`` and the ``experiments/`` scripts) share:
their arguments, the help request and the one-line error that names the problem (exit 2 for bad
input, 3 for a failed run)."""

from __future__ import annotations

import argparse
import sys
from typing import Mapping, Sequence

from apaa_jax.core.errors import ConfigError

__all__ = ["arguments", "asks_for_help", "fail", "int_argument", "OneLineParser", "add_statistics_options",
           "check_statistics_options"]

HELP_WORDS = ("-h", "--help", "help")


def arguments(argv: Sequence[str] | None) -> list[str]:
    """``argv``, or the process's own arguments when None."""
    return list(sys.argv[1:] if argv is None else argv)


def asks_for_help(argv: Sequence[str]) -> bool:
    return any(a in HELP_WORDS for a in argv)


def fail(err: BaseException | str, code: int) -> int:
    """Print ``error: ERR`` on stderr and return ``code``, the process's exit status."""
    print(f"error: {err}", file=sys.stderr)
    return code


def int_argument(args: Mapping[str, str], name: str, default: int, low: int | None = None) -> int:
    """``args[name]`` of a ``key=value`` command line as an int (``default`` if absent); ConfigError naming
    ``name`` if it is not an integer or, with ``low``, if it is below ``low``."""
    raw = args.get(name)
    if raw is None:
        return default
    try:
        value = int(raw)
    except ValueError:
        raise ConfigError(f"{name}: expected an integer, got {raw!r}") from None
    if low is not None and value < low:
        raise ConfigError(f"{name}: must be at least {low}; got {value}")
    return value


class OneLineParser(argparse.ArgumentParser):
    """argparse with its errors as one ``error: ... (see --help)`` line on stderr and exit code 2."""

    def error(self, message: str):
        print(f"error: {message} (see --help)", file=sys.stderr)
        raise SystemExit(2)


def add_statistics_options(p: argparse.ArgumentParser) -> None:
    """The options of the scripts that turn results into statistics (``experiments/plot.py``,
    ``experiments/compare_protocols.py``): the final window, the level, the bootstrap and its seed."""
    p.add_argument("--final-k", type=int, default=10, help="evaluations averaged into the final return (at most the last tenth of them)")
    p.add_argument("--level", type=float, default=0.95, help="confidence level of the intervals")
    p.add_argument("--boot", type=int, default=10_000, help="bootstrap resamples of the table's intervals")
    p.add_argument("--seed", type=int, default=0, help="seed of the bootstrap's generator")


def check_statistics_options(p: argparse.ArgumentParser, args: argparse.Namespace, *counts: str) -> None:
    """``p.error`` where ``add_statistics_options``' values (and the named ``counts``, e.g. ``band_boot``) are out of range."""
    names = ("final_k", "boot", *counts)
    if any(getattr(args, n) is not None and getattr(args, n) < 1 for n in names):  # None: the option's automatic value
        flags = [f"--{n.replace('_', '-')}" for n in names]
        p.error(f"{', '.join(flags[:-1])} and {flags[-1]} must be at least 1")
    if not 0 < args.level < 1:
        p.error(f"--level: must be in (0, 1); got {args.level}")
