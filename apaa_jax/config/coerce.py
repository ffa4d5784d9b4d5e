"""One value of a key, from a command line's string or a YAML scalar to its field's type, and the
checks of its range and, for a path, its length; ``parse_overrides`` splits ``key=value`` words.

Every refusal is one ``ConfigError`` that names the key and shows the value, cut short if long.
"""

from __future__ import annotations

import dataclasses
import math
import os
import typing
from typing import Any, Mapping, Sequence

import yaml

from apaa_jax.config.fields import MAX_INT, MAX_SEED, _type_name
from apaa_jax.config.plugins import plugin_names
from apaa_jax.core.errors import ConfigError

__all__ = ["parse_overrides", "NAME_MAX", "PATH_MAX"]

# Path limits of Linux filesystems: a name of at most 255 bytes, a path of at most 4,095.
NAME_MAX, PATH_MAX = 255, 4095


def _coerce(key: str, tp, value: Any, meta: Mapping[str, Any] | None = None) -> Any:
    """Turn a parsed YAML scalar (or a raw string) into the field's type, or raise ConfigError."""
    meta = meta or {}
    if isinstance(value, str) and tp is not str:
        try:
            value = yaml.safe_load(value)
        except yaml.YAMLError:
            raise ConfigError(f"{key}: cannot parse {_shown(value)} as {_type_name(tp)}") from None
        except (ValueError, OverflowError):  # an integer of more than 4,300 digits
            raise ConfigError(f"{key}: expected {_type_name(tp)} of at most {MAX_INT:,}; got {_shown(value)}") from None
    if tp is bool:
        if isinstance(value, bool):
            return value
        raise ConfigError(f"{key}: expected true or false, got {value!r}")
    if tp is int:
        if isinstance(value, bool):
            raise ConfigError(f"{key}: expected an integer, got {value!r}")
        if isinstance(value, float) and value.is_integer():
            return int(value)
        if isinstance(value, str):  # YAML 1.1 reads 1e6 as a string
            try:
                as_float = float(value)
            except ValueError:
                as_float = math.nan
            if as_float.is_integer():
                return int(as_float)
        if isinstance(value, int):
            return value
        raise ConfigError(f"{key}: expected an integer, got {_shown(value)}")
    if tp is float:
        if isinstance(value, bool):
            raise ConfigError(f"{key}: expected a number, got {value!r}")
        if isinstance(value, str):
            try:
                return float(value)
            except ValueError:
                raise ConfigError(f"{key}: expected a number, got {value!r}") from None
        if isinstance(value, (int, float)):
            return float(value)
        raise ConfigError(f"{key}: expected a number, got {value!r}")
    if tp is str:
        if value is None:
            return ""
        if isinstance(value, (str, int, float)) and not isinstance(value, bool):
            return str(value)
        raise ConfigError(f"{key}: expected a string, got {value!r}")
    if typing.get_origin(tp) is tuple and typing.get_args(tp)[0] is str:  # module names: ``plugins``
        return plugin_names(value)
    if typing.get_origin(tp) is tuple:
        item_low, allow_empty = meta.get("item_low", 1), meta.get("allow_empty", False)
        if value is None and allow_empty:
            return ()
        if isinstance(value, int) and not isinstance(value, bool):
            value = [value]
        if isinstance(value, str):
            value = [v for v in value.replace("(", "").replace(")", "").split(",") if v.strip()]
        if isinstance(value, (list, tuple)):
            try:
                items = tuple(int(v) for v in value)
            except (TypeError, ValueError):
                items = None
            if items is not None and (items or allow_empty) and all(i >= item_low for i in items):
                return items
        what = "positive integers" if item_low == 1 else f"integers >= {item_low}"
        raise ConfigError(f"{key}: expected a comma-separated list of {what}"
                          f"{' (or nothing)' if allow_empty else ''}, got {value!r}")
    raise TypeError(f"unsupported field type {tp} for {key}")


def _shown(value: Any, limit: int = 40) -> str:
    """``repr(value)``, cut to ``limit`` characters with its length told (a 5,000-digit number must
    not fill the error line)."""
    text = repr(value)
    return text if len(text) <= limit else f"{text[:limit - 3]}... ({len(text):,} characters)"


def _check_path(key: str, value: str) -> None:
    if not value:
        return
    encoded = os.fsencode(value)
    longest = max((len(part) for part in encoded.split(b"/")), default=0)
    if len(encoded) > PATH_MAX or longest > NAME_MAX:
        raise ConfigError(f"{key}: a path of at most {PATH_MAX:,} bytes whose names have at most {NAME_MAX} bytes "
                          f"each; got {len(encoded):,} bytes, its longest name {longest:,}")


def _check_range(key: str, f: dataclasses.Field, value: Any) -> None:
    m = f.metadata
    if m.get("choices") is not None and value not in m["choices"]:
        raise ConfigError(f"{key}: must be one of {', '.join(map(str, m['choices']))}; got {value!r}")
    low, high = m.get("low"), m.get("high")
    if low is None and high is None:
        return
    ok = True
    if low is not None:
        ok &= value > low if m["low_open"] else value >= low
    if high is not None:
        ok &= value < high if m["high_open"] else value <= high
    if isinstance(value, int) and high is None and value > (MAX_SEED if key == "seed" else MAX_INT):
        raise ConfigError(f"{key}: must be in [{low:g}, {MAX_SEED if key == 'seed' else MAX_INT}]; got {_shown(value)}")
    if not ok or (isinstance(value, float) and not math.isfinite(value)):
        lo = "-inf" if low is None else f"{low:g}"
        hi = "inf" if high is None else f"{high:g}"
        interval = ("(" if m["low_open"] or low is None else "[") + f"{lo}, {hi}" + (
            ")" if m["high_open"] or high is None else "]")
        raise ConfigError(f"{key}: must be in {interval}; got {_shown(value)}")


def parse_overrides(args: Sequence[str], *, later_wins: bool = False) -> dict[str, str]:
    """``["env=ant", "agent.alpha=0.2"]`` -> ``{"env": "ant", "agent.alpha": "0.2"}``.

    A key given twice is refused (a command line's ``seed=1 ... seed=2`` is a slip, not a choice),
    unless ``later_wins``: code that layers settings as ``BASE + ["key=value"]`` lets the later win."""
    out: dict[str, str] = {}
    for arg in args:
        key, sep, value = arg.partition("=")
        key, value = key.strip(), value.strip()
        if not sep or not key:
            raise ConfigError(f"{arg!r}: overrides are key=value (see --help for the keys)")
        if key in out and not later_wins:
            raise ConfigError(f"{key}: given twice ({key}={out[key]} and {key}={value}); give each key once")
        out[key] = value
    return out
