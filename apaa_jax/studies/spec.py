"""What a study is asked, as one dataclass of plain values (a ``GridSpec``, an ``AnswerSpec``, ...): built
from a command's parsed options (``from_options``), and handed to a child process as one JSON argument.

A study that runs parts of itself in fresh processes (the grid's ``--parallel`` workers, a pilot's arms, a
time-to-return run) launches ``python -m`` its own module with that argument (``child_command``); the
module's ``__main__`` reads it back (``child_payload``).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import typing
from pathlib import Path
from typing import Any, Mapping, Sequence, TypeVar

__all__ = ["from_options", "child_command", "child_payload"]

T = TypeVar("T")


def _is_path(hint: Any) -> bool:
    return hint is Path or Path in typing.get_args(hint)


def from_options(cls: type[T], options: argparse.Namespace | Mapping[str, Any]) -> T:
    """The dataclass ``cls`` from the entries of ``options`` named as its fields (the others passed over);
    a field annotated ``Path`` (or ``Path | None``) takes its value as a ``Path``."""
    values = vars(options) if isinstance(options, argparse.Namespace) else dict(options)
    hints = typing.get_type_hints(cls)
    fields = {}
    for field in dataclasses.fields(cls):
        if field.name in values:
            value = values[field.name]
            fields[field.name] = Path(value) if value is not None and _is_path(hints[field.name]) else value
    return cls(**fields)


def child_command(module: str, **payload: Any) -> list[str]:
    """``python -m module PAYLOAD``: a child process of the study ``module`` (a dataclass among the
    values goes as its fields, a ``Path`` as its text)."""
    plain = {k: dataclasses.asdict(v) if dataclasses.is_dataclass(v) else v for k, v in payload.items()}
    return [sys.executable, "-m", module, json.dumps(plain, default=str)]


def child_payload(argv: Sequence[str]) -> dict[str, Any]:
    """What ``child_command`` handed the child, from its arguments (``sys.argv[1:]``)."""
    if len(argv) != 1:
        raise SystemExit(f"expected one JSON argument (a child process of a study); got {len(argv)} arguments")
    return json.loads(argv[0])
