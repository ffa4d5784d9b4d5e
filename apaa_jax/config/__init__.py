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

The package's modules, one job each: ``fields`` (``TrainConfig`` and the constants its values are
read against), ``coerce`` (a value from a string or YAML to its field's type, range and path checks,
``parse_overrides``), ``build`` (the presets, ``build_config``'s layers, ``validate``, the round trip
through a dict), ``describe`` (the ``--help`` and README tables of the keys), ``plugins`` (the
user's modules imported first) and ``cli`` (what the command lines share). This module names
what they offer.
"""

from __future__ import annotations

from apaa_jax.agents.agent_config import LearnerConfig
from apaa_jax.config.build import available_presets, build_config, config_from_dict, config_to_dict
from apaa_jax.config.coerce import parse_overrides
from apaa_jax.config.describe import describe_fields, key_table
from apaa_jax.config.fields import AUTO, TASK_DERIVED, TrainConfig
from apaa_jax.core.errors import ConfigError

# Importable from here too, outside ``__all__`` (``NAME as NAME``: a re-export, which the linter does not call unused).
from apaa_jax.config.build import PRESET_DIR as PRESET_DIR, validate as validate
from apaa_jax.config.coerce import NAME_MAX as NAME_MAX, PATH_MAX as PATH_MAX
from apaa_jax.config.fields import DEFAULT_PRESET as DEFAULT_PRESET, NO_PRESET as NO_PRESET
from apaa_jax.config.fields import MAX_INT as MAX_INT, MAX_SEED as MAX_SEED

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
