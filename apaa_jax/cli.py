"""What the command lines (``train``, ``evaluate``, ``render`` and the ``experiments/`` scripts) share:
their arguments, the help request and the one-line error that names the problem (exit 2 for bad
input, 3 for a failed run)."""

from __future__ import annotations

import argparse
import sys
from typing import Sequence

__all__ = ["arguments", "asks_for_help", "fail", "OneLineParser"]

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


class OneLineParser(argparse.ArgumentParser):
    """argparse with its errors as one ``error: ... (see --help)`` line on stderr and exit code 2."""

    def error(self, message: str):
        print(f"error: {message} (see --help)", file=sys.stderr)
        raise SystemExit(2)
