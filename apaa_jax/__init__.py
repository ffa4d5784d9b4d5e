"""apaa_jax: APAA and its baselines as a vectorised, on-device JAX trainer."""

from apaa_jax import losses, networks
from apaa_jax.agents import ALGORITHMS, AgentState, get_agent
from apaa_jax.config import AgentConfig, ConfigError, TrainConfig, build_config
from apaa_jax.envs import ENV_NAMES, make_env
from apaa_jax.types import Transition

__all__ = [
    "losses",
    "networks",
    "ALGORITHMS",
    "AgentState",
    "get_agent",
    "AgentConfig",
    "TrainConfig",
    "ConfigError",
    "build_config",
    "ENV_NAMES",
    "make_env",
    "Transition",
    "train",
    "load_policy",
]


def train(cfg, **kwargs):
    """Train a config end to end (see ``apaa_jax.loop.train``)."""
    from apaa_jax.loop import train as _train

    return _train(cfg, **kwargs)


def load_policy(path, seed: int = 0):
    """A jitted ``act(obs) -> action`` of a saved run's policy mean (see ``apaa_jax.evaluate.load_policy``)."""
    from apaa_jax.evaluate import load_policy as _load_policy

    return _load_policy(path, seed)
