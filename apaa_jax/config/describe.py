"""The tables of the keys: ``--help``'s (``describe_fields``) and the README's (``key_table``), both
from the same rows (``_key_rows``): each key's type, bare value, the preset's value and doc."""

from __future__ import annotations

import dataclasses
from typing import Any

from apaa_jax import agents  # its registry is read at each call: a test may extend it
from apaa_jax.agents.agent_config import flatten_dotted
from apaa_jax.config.build import _fresh, _load_preset
from apaa_jax.config.fields import DEFAULT_PRESET, NO_PRESET, _config_fields, _field_type, _type_name, _value

__all__ = ["describe_fields", "key_table"]

def _table_value(value: Any) -> str:
    return ",".join(map(str, value)) if isinstance(value, tuple) else str(value)


def _key_rows(algo: str | None = None, preset: str = DEFAULT_PRESET) -> list[tuple[str, str, str, str, str]]:
    """(key, type, bare value, the preset's value, doc) for every key, in field order.

    The preset's value is what its ``defaults`` set, followed by ``per task`` / ``per algorithm``
    where its ``envs`` / ``algos`` sections set the key too (or the algorithms' config classes give
    it different defaults); empty where it leaves the key bare. Without ``algo`` the agent keys are
    every registered algorithm's, their bare value the first class's. With ``algo``: the run's keys
    and the fields of ``algo``'s config class, valued as ``algo`` gets them (its class's defaults;
    the preset's ``algos`` section for it over its ``defaults``; ``per task`` where an env section
    sets the key for it).
    """
    data = _load_preset(preset) if preset != NO_PRESET else {}
    spec = agents.algorithm(algo) if algo is not None else None
    env_sections = data.get("envs") or {}
    in_defaults = flatten_dotted(data.get("defaults") or {})
    per_task = {k for section in env_sections.values()
                for k in flatten_dotted({k: v for k, v in (section or {}).items() if k != "algos"})}
    if spec is None:
        fields = list(_config_fields())
        values = {key: f.default for key, f, _ in fields}
        per_algo = {k for section in (data.get("algos") or {}).values() for k in flatten_dotted(section or {})}
        per_algo |= {k for section in env_sections.values() for algo_section in
                     ((section or {}).get("algos") or {}).values() for k in flatten_dotted(algo_section or {})}
        own_defaults: dict[str, set] = {}
        for name in agents.ALGORITHMS:
            for f in dataclasses.fields(agents.algorithm(name).config):
                own_defaults.setdefault("agent." + f.name, set()).add(f.default)
        per_algo |= {key for key, defaults in own_defaults.items() if len(defaults) > 1}
    else:
        fields, bare = list(_config_fields(spec.config)), _fresh(algo)
        values = {key: _value(bare, key) for key, _, _ in fields}
        in_defaults |= flatten_dotted((data.get("algos") or {}).get(algo) or {})
        per_task |= {k for section in env_sections.values()
                     for k in flatten_dotted(((section or {}).get("algos") or {}).get(algo) or {})}
        per_algo = set()
    rows = []
    for key, f, owner in fields:
        value = values[key]
        preset_value = ", ".join(part for part in (_table_value(in_defaults[key]) if key in in_defaults else "",
                                                   "per task" if key in per_task else "",
                                                   "per algorithm" if key in per_algo else "") if part)
        if key == "preset":
            value, preset_value = NO_PRESET, preset
        rows.append((key, _type_name(_field_type(owner, f)), _table_value(value), preset_value, f.metadata["doc"]))
    return rows


def describe_fields(algo: str | None = None, preset: str = DEFAULT_PRESET) -> str:
    """The ``--help`` table: every key with its type, bare value, the preset's value and doc; with
    ``algo``, only the keys that algorithm reads, valued as it gets them (``_key_rows``)."""
    shown = preset + (" (default)" if preset == DEFAULT_PRESET else "")
    head = f"  {'key':<30} {'type':<12} {'bare':<10} {shown:<16} meaning"
    return "\n".join([head] + [f"  {key:<30} {tp:<12} {value:<10} {value_in_preset:<16} {doc}"
                               for key, tp, value, value_in_preset, doc in _key_rows(algo, preset)])


def key_table() -> str:
    """The README's key table (markdown), from the same rows as ``--help``; a test keeps README equal to it."""
    def cell(text: str) -> str:
        return text.replace("|", "\\|")
    lines = [f"| key | bare (`preset=none`) | `{DEFAULT_PRESET}` (default) | meaning |", "| --- | --- | --- | --- |"]
    lines += [f"| `{key}` | {cell(value)} | {cell(preset)} | {cell(doc)} |" for key, _, value, preset, doc in _key_rows()]
    return "\n".join(lines)
