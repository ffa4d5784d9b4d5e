"""The typed configuration: every number of the paper's Table 1 and every choice of docs/algorithm.md is a field.

``TrainConfig`` holds the run (env, seeds, budget, loop shape); its ``agent`` field, an instance of
the run's algorithm's config class (its registration's ``config``, a ``LearnerConfig`` subclass:
``apaa_jax.agents.agent_config``), holds the learner's hyperparameters. Both are frozen dataclasses, so a
jitted function can close over them. Each field carries a one-line ``doc`` and the range it allows
in its metadata; ``validate`` checks them all and raises ``ConfigError`` with a message that names
the key.

Configs are built as: dataclass defaults (the algorithm's config class's own) < preset file
(``preset=NAME``, a YAML file in ``apaa_jax/config/presets/``: its ``defaults``, then its optional sections
for the algorithm (``algos``), for the env (``envs``) and for the algorithm on that env
(``envs.<env>.algos``)) < shared overrides < ``key=value`` overrides.

The agent keys are the fields of the algorithms' config classes; each algorithm reads the fields
of its own (``apaa_jax.agents.base.Algorithm.config``), a run's config holds those, config.yaml
saves them and ``--help algo=NAME`` lists them. A preset, a shared override (a grid's ``--set``,
which spans algorithms) or a saved config.yaml may set any registered algorithm's keys and each
run takes those of its own class, while a ``key=value`` override of a key its class lacks is
refused (it would change nothing).

A key of ``TASK_DERIVED`` may be given the value ``auto`` in any layer: the config then holds the
value derived from the run's task registration (``apaa_jax.envs.EnvSpec``), e.g. SAC-t's target
entropy −|A|/2 from the task's action size, so that a preset states the rule once and a task
registered later gets it too.
"""

from __future__ import annotations

import dataclasses
import math
import os
import typing
from pathlib import Path
from typing import Any, Mapping, Sequence

import yaml

from apaa_jax import agents, envs  # their registries are read at each call: a test may extend them
from apaa_jax.agents.agent_config import CriticHeadConfig, LearnerConfig, field, flatten_dotted
from apaa_jax.config.plugins import import_plugins, plugin_names
from apaa_jax.core.errors import ConfigError
from apaa_jax.envs.physics import PHYSICS

__all__ = [
    "LearnerConfig",
    "TrainConfig",
    "ConfigError",
    "build_config",
    "parse_overrides",
    "config_to_dict",
    "config_from_dict",
    "describe_fields",
    "key_table",
    "available_presets",
    "AUTO",
    "TASK_DERIVED",
]

PRESET_DIR = Path(__file__).parent / "presets"
DEFAULT_PRESET = "fast"  # the recipe every run gets unless it names another preset
NO_PRESET = "none"  # the bare field values below, with no preset under them

# The value that asks for a key's value derived from the run's task (a key of ``TASK_DERIVED``).
AUTO = "auto"
# The keys that may be ``auto``, each with the rule that derives its value from the task's registration.
TASK_DERIVED: dict[str, typing.Callable[[envs.EnvSpec], Any]] = {
    "agent.target_entropy": lambda spec: -spec.action_size / 2,  # Brax SAC's H̄ = −|A|/2 (docs/presets.md)
}


@dataclasses.dataclass(frozen=True)
class TrainConfig:
    """One training run: environment, seeds, budget and loop shape. Steps count per seed."""

    env: str = field("pendulum", "task name, one registered (apaa_jax.envs.register_env; --help lists them); "
                                 "pendulum, the default, is a CPU-sized demo")
    algo: str = field("apaa", "algorithm (see apaa_jax.agents.ALGORITHMS)")
    plugins: tuple[str, ...] = field((), "modules imported before the config is built, each registering algorithms or "
                                         "tasks of its own (apaa_jax.agents.register, apaa_jax.envs.register_env), "
                                         "e.g. plugins=my_lab.algos; kept in config.yaml, so resume, evaluate and "
                                         "render import them too (apaa_jax.config.plugins)", allow_empty=True)
    preset: str = field(DEFAULT_PRESET, "preset applied under the overrides (a file in apaa_jax/config/presets/): fast, the "
                                        "default recipe with a budget per task; throughput, thousands of envs and "
                                        "large batches; paper, the paper protocol; none")
    seed: int = field(0, "first seed; seed index i of the run uses seed + i", low=0)
    num_seeds: int = field(1, "independent seeds trained side by side (vmapped)", low=1)
    devices: tuple[int, ...] = field((), "ids of the local devices the seeds are spread over (num_seeds must be a "
                                         "multiple of their number); empty = all devices", item_low=0,
                                     allow_empty=True)
    num_envs: int = field(1, "environments per seed stepped together (paper protocol: 1)", low=1)
    total_steps: int = field(10_000, "environment steps per seed (rounded up to whole evaluation periods)", low=1)
    warmup_steps: int = field(2_000, "environment steps per seed of uniform random actions before learning "
                                     "(the paper names none)", low=0)
    updates_per_step: int = field(1, "gradient iterations per vectorised environment step (paper: 1)", low=1)
    batch_size: int = field(256, "transitions per gradient iteration and seed", low=1)
    buffer_size: int = field(1_000_000, "replay capacity per seed, in transitions", low=1)
    n_step: int = field(1, "n-step returns: each target sums up to n rewards of the sampled transition's env "
                           "and bootstraps with γ^n (fewer at an episode's end); 1 = the paper's one-step "
                           "target (apaa_jax.core.replay.sample_n_step)", low=1)
    episode_length: int = field(0, "time limit of an episode, reaching it truncates (bootstraps); 0 = the task's own (1000; pendulum 200)", low=0)
    ls_iterations: int = field(0, "line-search iterations per MuJoCo solver iteration of the MJX tasks; 0 = the "
                               "task's own (MuJoCo's 50; ant and humanoid 4). Under vmap every one is computed for every env, "
                               "so the cap sets the step's cost (apaa_jax.envs.set_ls_iterations)", low=0)
    start_pool: int = field(0, "initial states each env draws once from the task's reset distribution and starts "
                               "every later episode from, one picked uniformly; keeps the simulator's reset out of the "
                               "training loop's program (a smaller compile, no batched reset when episodes end); "
                               "0 = a fresh reset per episode. Evaluation always resets afresh "
                               "(apaa_jax.envs.VectorEnv.auto_reset)", low=0)
    physics: str = field("jax", "implementation of MJX that steps the MJX tasks: jax (any device) or warp (MuJoCo "
                                "Warp: NVIDIA GPUs, or slowly on a CPU without one; the warp extra); no preset sets "
                                "warp until it is measured (docs/presets.md; apaa_jax.envs.physics)",
                         choices=PHYSICS)
    eval_every: int = field(2_500, "environment steps per seed between evaluations (paper: 500)", low=1)
    eval_episodes: int = field(10, "evaluation episodes per seed, run in parallel with the policy mean", low=1)
    buffer_bias: bool = field(False, "at each evaluation also measure the buffer-state value bias, the paper's Fig. 5: "
                                     "the learner's Q(s, a) at buffer_bias_states collected (state, action) pairs "
                                     "against the discounted return of rollouts from them, ⌈log 0.01 / log γ⌉ steps "
                                     "of the current policy (docs/algorithm.md#value-bias; its cost: BENCHMARKS.md)")
    buffer_bias_states: int = field(1000, "K, the (state, action) pairs per seed the buffer-state value bias keeps, a "
                                          "uniform sample of every collected state with the action taken in it, and "
                                          "rolls out from (paper: 1,000)", low=1)
    run_dir: str = field("", "where the run writes; '' = runs/<env>-<algo>-<time>")
    overwrite: bool = field(False, "allow writing into an existing non-empty run_dir")
    tensorboard: bool = field(True, "write TensorBoard event files beside metrics.jsonl")
    checkpoint_every: int = field(100_000, "environment steps per seed between checkpoints in run_dir/checkpoints "
                                           "(rounded up to whole evaluation periods); 0 = only at the end", low=0)
    keep_checkpoints: int = field(2, "newest checkpoints kept; an older one is deleted only once a newer one "
                                     "is complete", low=1)
    checkpoint_buffer: bool = field(True, "save the replay buffers in checkpoints; false makes them much smaller "
                                          "but resuming inexact (the buffers restart empty)")
    resume: str = field("", "run directory to continue from its newest valid checkpoint ('' = a new run); "
                            "only total_steps and output keys may change")
    agent: LearnerConfig = dataclasses.field(default_factory=lambda: agents.algorithm(TrainConfig.algo).config(),
                                             metadata=dict(doc="learner hyperparameters: the algorithm's config"))

    @property
    def iterations_per_epoch(self) -> int:
        """Vectorised env steps (each of ``num_envs`` envs) between two evaluations."""
        return max(1, math.ceil(self.eval_every / self.num_envs))

    @property
    def steps_per_epoch(self) -> int:
        """Environment steps per seed collected by one epoch."""
        return self.iterations_per_epoch * self.num_envs

    @property
    def num_epochs(self) -> int:
        return math.ceil(self.total_steps / self.steps_per_epoch)


# --------------------------------------------------------------------------- parsing


def _agent_fields() -> dict[str, tuple[dataclasses.Field, type[LearnerConfig]]]:
    """Every agent key of the registered algorithms' config classes, each once, in the order of
    registration and fields: its field and the first class holding it."""
    out: dict[str, tuple[dataclasses.Field, type[LearnerConfig]]] = {}
    for name in agents.ALGORITHMS:
        agent_class = agents.algorithm(name).config
        for f in dataclasses.fields(agent_class):
            out.setdefault(f.name, (f, agent_class))
    return out


def _config_fields(agent_class: type[LearnerConfig] | None = None):
    """(dotted key, field, owning class) for every key of a config whose agent section is an
    ``agent_class``: the run's keys, then ``agent.`` and its fields; without one, every
    registered algorithm's agent keys (``_agent_fields``)."""
    yield from ((f.name, f, TrainConfig) for f in dataclasses.fields(TrainConfig) if f.name != "agent")
    agent_fields = (_agent_fields().values() if agent_class is None
                    else ((f, agent_class) for f in dataclasses.fields(agent_class)))
    yield from (("agent." + f.name, f, owner) for f, owner in agent_fields)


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


def _field_type(cls, f):
    return typing.get_type_hints(cls)[f.name]


def _type_name(tp) -> str:
    if typing.get_origin(tp) is tuple:
        return "list of str" if typing.get_args(tp)[0] is str else "list of int"
    return getattr(tp, "__name__", str(tp))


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


# Integers the device counts in int32 (env steps, buffer slots, iterations); seeds are uint32 PRNG keys.
MAX_INT = 2**31 - 1
MAX_SEED = 2**32 - 1
# Path limits of Linux filesystems: a name of at most 255 bytes, a path of at most 4,095.
NAME_MAX, PATH_MAX = 255, 4095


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


# --------------------------------------------------------------------------- serialisation


def _value(cfg: TrainConfig, key: str) -> Any:
    value = cfg
    for part in key.split("."):
        value = getattr(value, part)
    return value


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
