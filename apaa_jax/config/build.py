"""Building a config and checking it: the presets (the files of ``apaa_jax/config/presets/``), the
layers ``build_config`` sets one over another (its docstring lists them, bottom to top), ``validate``,
and a config's round trip through a plain dict, as config.yaml holds it (``config_to_dict``,
``config_from_dict``)."""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any, Mapping, Sequence

import yaml

from apaa_jax import agents, envs  # their registries are read at each call: a test may extend them
from apaa_jax.agents.agent_config import CriticHeadConfig, flatten_dotted
from apaa_jax.config.coerce import _check_path, _check_range, _coerce, parse_overrides
from apaa_jax.config.fields import (AUTO, DEFAULT_PRESET, MAX_INT, MAX_SEED, NO_PRESET, TASK_DERIVED, TrainConfig,
                                    _agent_fields, _config_fields, _field_type, _value)
from apaa_jax.config.plugins import import_plugins
from apaa_jax.core.errors import ConfigError

__all__ = ["build_config", "validate", "config_to_dict", "config_from_dict", "available_presets", "PRESET_DIR"]

PRESET_DIR = Path(__file__).parent / "presets"


def available_presets() -> list[str]:
    """The preset names ``preset=`` takes: the files in ``apaa_jax/config/presets/``, and ``none``."""
    return sorted(p.stem for p in PRESET_DIR.glob("*.yaml")) + [NO_PRESET]


def _load_preset(name: str) -> dict[str, Any]:
    path = PRESET_DIR / f"{name}.yaml"
    if not path.is_file():
        raise ConfigError(f"preset: unknown preset {name!r}; available: {', '.join(available_presets())}")
    with path.open() as fh:
        data = yaml.safe_load(fh) or {}
    if not isinstance(data, dict) or not set(data) <= {"description", "defaults", "algos", "envs"}:
        raise ConfigError(f"preset: {path.name} must hold only 'description', 'defaults', 'algos' and 'envs'")
    env_sections = data.get("envs") or {}
    sections = [("algos", data.get("algos"), agents.ALGORITHMS), ("envs", env_sections, envs.ENV_NAMES)]
    sections += [(f"envs.{env}.algos", (env_sections[env] or {}).get("algos"), agents.ALGORITHMS)
                 for env in env_sections]
    for section, names, allowed in sections:
        if unknown := sorted(set(names or {}) - set(allowed)):
            raise ConfigError(f"preset: {path.name}'s {section} section names {', '.join(map(repr, unknown))}; "
                              f"allowed: {', '.join(allowed)}")
    return data


def _algorithm(algo: str):
    """The registration of ``algo`` (``apaa_jax.agents.algorithm``); ConfigError naming the registered
    algorithms if there is none (before any layer is applied: each algorithm has keys of its own)."""
    if algo not in agents.ALGORITHMS:
        raise ConfigError(f"algo: unknown algorithm {algo!r}; allowed: {', '.join(agents.ALGORITHMS)}")
    return agents.algorithm(algo)


def _fresh(algo: str) -> TrainConfig:
    """The bare config of a run of ``algo``: its agent section of the algorithm's config class."""
    return TrainConfig(algo=algo, agent=_algorithm(algo).config())


def _taken(flat: Mapping[str, Any], algo: str, *, strict: bool) -> dict[str, Any]:
    """``flat`` without the agent keys of other algorithms' config classes that ``algo``'s lacks (a
    preset's, a shared override's or a saved config's value of one is not taken); ``strict`` (a
    ``key=value`` override) refuses one instead. A key that no registered algorithm has is left
    for ``_apply`` to refuse."""
    spec = _algorithm(algo)
    known = _agent_fields()
    out = {}
    for key, value in flat.items():
        section, _, name = key.rpartition(".")
        if section == "agent" and name in known and name not in spec.keys:
            if strict:
                raise ConfigError(f"{key}: algo={algo} does not read it; its agent keys: {', '.join(spec.keys)}")
            continue
        out[key] = value
    return out


def _unknown_key_message(key: str, known: Sequence[str]) -> str:
    leaf = key.rsplit(".", 1)[-1]
    similar = [k for k in known if k.rsplit(".", 1)[-1] == leaf]
    hint = f"; did you mean {similar[0]}?" if similar else "; run with --help to list the keys"
    return f"{key}: unknown config key{hint}"


def _apply(cfg: TrainConfig, flat: Mapping[str, Any]) -> TrainConfig:
    """Return ``cfg`` with dotted-key values set, each coerced to its field's type."""
    leaves = {k: (f, owner) for k, f, owner in _config_fields(type(cfg.agent))}
    sections: dict[str, dict[str, Any]] = {"": {}}
    for key, raw in flat.items():
        if key not in leaves:
            raise ConfigError(_unknown_key_message(key, list(leaves)))
        f, owner = leaves[key]
        section, _, name = key.rpartition(".")
        sections.setdefault(section, {})[name] = _coerce(key, _field_type(owner, f), raw, f.metadata)
    agent = dataclasses.replace(cfg.agent, **sections.get("agent", {}))
    return dataclasses.replace(cfg, **sections[""], agent=agent)


def _as_flat(overrides: Mapping[str, Any] | Sequence[str]) -> dict[str, Any]:
    return flatten_dotted(overrides) if isinstance(overrides, Mapping) else parse_overrides(overrides, later_wins=True)


def build_config(overrides: Mapping[str, Any] | Sequence[str] = (), *,
                 shared: Mapping[str, Any] | Sequence[str] = ()) -> TrainConfig:
    """Defaults < preset < the preset's section for the algorithm < its section for the env < that env
    section's own section for the algorithm < ``shared`` < ``overrides``; validated.

    The preset is ``DEFAULT_PRESET`` unless the overrides name another; ``preset=none`` (or an
    empty value) leaves the field values bare: ``TrainConfig``'s, and the algorithm's config class's
    (DDPG's and TD3's own target actor, ``apaa_jax.agents.ddpg.DdpgConfig``). Agent keys the
    algorithm's class lacks are taken from none of the layers; an ``overrides`` key of that kind is
    refused, a ``shared`` one (a setting of several runs of different algorithms,
    as a grid's ``--set``) is passed over as a preset's is.

    A key of ``TASK_DERIVED`` whose last value in these layers is ``auto`` gets the value its rule derives
    from the run's task (the fast and throughput presets' ``agent.target_entropy``).

    ``overrides`` and ``shared`` are mappings of dotted keys or lists of ``key=value`` strings; in a
    list a later item for a key wins over an earlier one (the command lines refuse a key given twice:
    ``parse_overrides``).
    """
    flat, common = _as_flat(overrides), _as_flat(shared)
    given = {**common, **flat}
    import_plugins(given.get("plugins"))  # before their algorithms and tasks are looked up
    algo = str(given.get("algo", TrainConfig.algo))
    derived: set[str] = set()  # the keys whose last value set is ``auto``

    def under(cfg: TrainConfig, layer: Mapping[str, Any] | None) -> TrainConfig:
        return _layer(cfg, flatten_dotted(layer or {}), algo, derived, strict=False)

    cfg = _fresh(algo)
    preset = str(given.get("preset", DEFAULT_PRESET) or NO_PRESET)
    if preset != NO_PRESET:
        data = _load_preset(preset)
        cfg = under(cfg, data.get("defaults"))
        env = str(given.get("env", cfg.env))
        env_section = dict((data.get("envs") or {}).get(env) or {})
        env_algos = env_section.pop("algos", None) or {}
        for section in ((data.get("algos") or {}).get(algo), env_section, env_algos.get(algo)):
            cfg = under(cfg, section)
    cfg = under(cfg, common)
    cfg = _derive(_layer(cfg, flat, algo, derived, strict=True), derived)
    cfg = dataclasses.replace(cfg, preset=preset)  # the preset, by name
    validate(cfg)
    return cfg


def _layer(cfg: TrainConfig, flat: Mapping[str, Any], algo: str, derived: set[str], *, strict: bool) -> TrainConfig:
    """``cfg`` with one layer's dotted values set (those ``algo`` takes: ``_taken``). A key of
    ``TASK_DERIVED`` valued ``auto`` is added to ``derived`` instead, for ``_derive`` to set once the
    run's task is known; a layer that sets such a key to a value takes it out again."""
    flat = _taken(flat, algo, strict=strict)
    auto = {key for key, value in flat.items() if key in TASK_DERIVED and value == AUTO}
    derived.difference_update(flat)
    derived.update(auto)
    return _apply(cfg, {key: value for key, value in flat.items() if key not in auto})


def _derive(cfg: TrainConfig, derived: set[str]) -> TrainConfig:
    """``cfg`` with each key of ``derived`` set by its ``TASK_DERIVED`` rule from the registration of
    ``cfg.env``. An unknown task leaves them as they are, for ``validate`` to refuse the task."""
    if not derived or cfg.env not in envs.ENV_NAMES:
        return cfg
    spec = envs.env_spec(cfg.env)
    return _apply(cfg, {key: TASK_DERIVED[key](spec) for key in sorted(derived)})


def validate(cfg: TrainConfig) -> None:
    """Check every field's range and the cross-field rules; raise ConfigError naming the key."""
    for key, f, _ in _config_fields(type(cfg.agent)):
        _check_range(key, f, _value(cfg, key))
    try:
        envs.env_spec(cfg.env)
    except ValueError as err:  # the registry's message, naming the registered tasks
        raise ConfigError(str(err)) from None
    if type(cfg.agent) is not (agent_class := _algorithm(cfg.algo).config):
        raise ConfigError(f"agent: algo={cfg.algo} takes a {agent_class.__name__}; got a {type(cfg.agent).__name__} "
                          f"(build the config with build_config)")
    if isinstance(cfg.agent, CriticHeadConfig) and (error := cfg.agent.support_error()):
        raise ConfigError(error)
    if error := envs.ls_iterations_error(cfg.env, cfg.ls_iterations) or envs.physics_error(cfg.env, cfg.physics):
        raise ConfigError(error)
    _check_path("run_dir", cfg.run_dir)
    _check_path("resume", cfg.resume)
    if cfg.seed + cfg.num_seeds - 1 > MAX_SEED:  # PRNGKey(seed + i) of a uint32: past it, seeds would repeat
        raise ConfigError(f"seed: seed + num_seeds - 1 must be at most {MAX_SEED} (the PRNG key is a uint32); "
                          f"allowed: seed <= {MAX_SEED - cfg.num_seeds + 1} with num_seeds={cfg.num_seeds}; got {cfg.seed}")
    if cfg.num_epochs * cfg.steps_per_epoch > MAX_INT:
        raise ConfigError(f"total_steps: at most {MAX_INT:,} env steps per seed once rounded up to whole epochs of "
                          f"{cfg.steps_per_epoch:,} (the device counts them in int32); got {cfg.total_steps:,}")
    if cfg.buffer_bias and cfg.agent.discount >= 1.0:
        raise ConfigError(f"buffer_bias: its rollouts stop where γ^t < 0.01, so it needs agent.discount < 1; "
                          f"got {cfg.agent.discount:g} (set buffer_bias=false)")
    if cfg.batch_size > cfg.buffer_size:
        raise ConfigError(f"batch_size: must not exceed buffer_size ({cfg.buffer_size}); got {cfg.batch_size}")
    if cfg.buffer_size < cfg.num_envs:
        raise ConfigError(f"buffer_size: must hold at least one step of every env (num_envs={cfg.num_envs}); "
                          f"got {cfg.buffer_size}")
    if cfg.n_step * cfg.num_envs > cfg.buffer_size:
        raise ConfigError(f"n_step: the buffer must hold n_step steps of every env (buffer_size={cfg.buffer_size}, "
                          f"num_envs={cfg.num_envs}): at most {cfg.buffer_size // cfg.num_envs}; got {cfg.n_step}")


def config_to_dict(cfg: TrainConfig) -> dict[str, Any]:
    """A nested plain dict (tuples as lists) fit for YAML or JSON; its ``agent`` section the fields
    of the algorithm's config."""
    def plain(v):
        return list(v) if isinstance(v, tuple) else v
    d = {f.name: plain(getattr(cfg, f.name)) for f in dataclasses.fields(cfg) if f.name != "agent"}
    d["agent"] = {f.name: plain(getattr(cfg.agent, f.name)) for f in dataclasses.fields(cfg.agent)}
    return d


def config_from_dict(data: Mapping[str, Any], overrides: Mapping[str, Any] | None = None) -> TrainConfig:
    """Inverse of ``config_to_dict``, then ``overrides`` (dotted or nested keys) on top: every key
    checked and coerced (an ``auto`` value derived from the task as ``build_config`` derives it), no
    preset re-applied. ``data`` may hold other algorithms' agent keys (a config.yaml written while
    every run's config held every algorithm's keys): they are passed over; ``overrides`` may not
    (``build_config``'s rule)."""
    flat, asked = flatten_dotted(data), flatten_dotted(overrides or {})
    import_plugins(asked.get("plugins", flat.get("plugins")))  # a saved run's own algorithm or task, say
    algo = str(asked.get("algo", flat.get("algo", TrainConfig.algo)))
    derived: set[str] = set()
    cfg = _layer(_fresh(algo), flat, algo, derived, strict=False)
    cfg = _derive(_layer(cfg, asked, algo, derived, strict=True), derived)
    validate(cfg)
    return cfg
