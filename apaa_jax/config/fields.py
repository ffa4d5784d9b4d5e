"""``TrainConfig``, the run's fields, and the constants its values are read against.

Each field carries its one-line ``doc`` and the range it allows in its metadata
(``apaa_jax.agents.agent_config.field``); the run's agent section is the algorithm's own config class.
The helpers below walk the keys of a config by their dotted names (``agent.alpha``), as the layers,
the checks and the help tables name them.
"""

from __future__ import annotations

import dataclasses
import math
import typing
from typing import Any

from apaa_jax import agents, envs  # their registries are read at each call: a test may extend them
from apaa_jax.agents.agent_config import LearnerConfig, field
from apaa_jax.envs.physics import PHYSICS

__all__ = ["TrainConfig", "DEFAULT_PRESET", "NO_PRESET", "AUTO", "TASK_DERIVED", "MAX_INT", "MAX_SEED"]

DEFAULT_PRESET = "fast"  # the recipe every run gets unless it names another preset
NO_PRESET = "none"  # the bare field values below, with no preset under them

# The value that asks for a key's value derived from the run's task (a key of ``TASK_DERIVED``).
AUTO = "auto"
# The keys that may be ``auto``, each with the rule that derives its value from the task's registration.
TASK_DERIVED: dict[str, typing.Callable[[envs.EnvSpec], Any]] = {
    "agent.target_entropy": lambda spec: -spec.action_size / 2,  # Brax SAC's H̄ = −|A|/2 (docs/presets.md)
}

# Integers the device counts in int32 (env steps, buffer slots, iterations); seeds are uint32 PRNG keys.
MAX_INT = 2**31 - 1
MAX_SEED = 2**32 - 1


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


def _value(cfg: TrainConfig, key: str) -> Any:
    """The value of the dotted ``key`` in ``cfg`` (``agent.alpha``: ``cfg.agent.alpha``)."""
    value = cfg
    for part in key.split("."):
        value = getattr(value, part)
    return value


def _field_type(cls, f):
    """The type of field ``f`` of ``cls``, its annotation resolved (the module's are strings)."""
    return typing.get_type_hints(cls)[f.name]


def _type_name(tp) -> str:
    """A field type as ``--help`` and the errors name it: ``int``, ``list of int``, ..."""
    if typing.get_origin(tp) is tuple:
        return "list of str" if typing.get_args(tp)[0] is str else "list of int"
    return getattr(tp, "__name__", str(tp))
