"""agent.compute_dtype=bfloat16, mixed precision (docs/algorithm.md#the-networks): the matmuls run in bf16,
while the parameters, optimiser states and every network's outputs stay float32, and it still learns."""

import dataclasses
import functools
import json
import os
import subprocess
import sys

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import yaml
from conftest import LEARN, LEARNED_RETURN

from apaa_jax.agents.agent_config import LearnerConfig
from apaa_jax.agents import ALGORITHMS, algorithm, apaa, get_agent
from apaa_jax.core.networks import (MLP, APAAActor, Critic, DeterministicPolicy, EnsembleHead, EnsembleTrunk,
                               GaussianPolicy, TwinCritic, compute_dtype)
from apaa_jax.core.testing import random_transitions

OBS, ACT, B = 5, 2, 32
# τ_a < 1 keeps a separate target actor and LayerNorm puts its parameters into the critics: more leaves to check.
BF16 = {name: algorithm(name).config(hidden_sizes=(32, 32), tau_actor=0.5, critic_layer_norm=True,
                                     compute_dtype="bfloat16") for name in ALGORITHMS}
# bf16 keeps 8 significant bits (a relative rounding of 2^-9 ≈ 0.002 a cast); two layers of 32 stay well inside this.
RTOL = 2e-2


def test_compute_dtype_names():
    assert compute_dtype("float32") == jnp.float32 and compute_dtype("bfloat16") == jnp.bfloat16
    assert LearnerConfig().compute_dtype == "float32"
    with pytest.raises(ValueError, match="agent.compute_dtype"):
        compute_dtype("float16")


# --------------------------------------------------------------------------- the learners' states


@functools.lru_cache(maxsize=None)
def _init_and_update(name):
    agent = get_agent(name)
    state = jax.jit(agent.init, static_argnums=(1, 2, 3))(jax.random.PRNGKey(0), OBS, ACT, BF16[name])
    batch = random_transitions(jax.random.PRNGKey(1), B, OBS, ACT)
    new, metrics = jax.jit(agent.update)(state, batch, jax.random.PRNGKey(2))
    return state, new, metrics


def _dtypes(tree):
    return {str(leaf.dtype) for leaf in jax.tree.leaves(tree)}


def _float_dtypes(tree):
    return {str(leaf.dtype) for leaf in jax.tree.leaves(tree) if jnp.issubdtype(leaf.dtype, jnp.floating)}


@pytest.mark.parametrize("name", ALGORITHMS)
def test_bf16_parameters_and_optimiser_states_are_float32(name):
    state, new, metrics = _init_and_update(name)
    for s in (state, new):
        params = (s.actor_params, s.target_actor_params, s.critic_params, s.target_critic_params, s.extra_params)
        assert _dtypes(params) == {"float32"}, name
        # Adam's moments are float32; its step counts are the only other leaves, int32 scalars
        opt = (s.actor_opt_state, s.critic_opt_state, s.extra_opt_state)
        assert _float_dtypes(opt) == {"float32"}, name
        assert all(leaf.dtype == jnp.int32 and leaf.shape == () for leaf in jax.tree.leaves(opt)
                   if not jnp.issubdtype(leaf.dtype, jnp.floating)), name
    assert jax.tree.map(lambda x: (x.shape, x.dtype), state.critic_params) == \
        jax.tree.map(lambda x: (x.shape, x.dtype), new.critic_params)
    assert any(not np.array_equal(a, b) for a, b in zip(jax.tree.leaves(state.critic_params),
                                                        jax.tree.leaves(new.critic_params))), name
    for key, value in metrics.items():
        assert value.dtype == jnp.float32 and bool(jnp.isfinite(value)), (name, key, value)


@pytest.mark.parametrize("name", ALGORITHMS)
def test_bf16_acts_and_values_in_float32(name):
    state, _, _ = _init_and_update(name)
    agent = get_agent(name)
    batch = random_transitions(jax.random.PRNGKey(3), B, OBS, ACT)
    for deterministic in (False, True):
        action = jax.jit(agent.act, static_argnums=(3,))(state, batch.obs, jax.random.PRNGKey(4), deterministic)
        assert action.dtype == jnp.float32 and action.shape == (B, ACT)
    q = jax.jit(agent.q_value)(state, batch.obs, batch.action)
    assert q.dtype == jnp.float32 and q.shape == (B,) and bool(jnp.all(jnp.isfinite(q)))


# --------------------------------------------------------------------------- each network

_X = jax.random.normal(jax.random.PRNGKey(10), (B, OBS))
_A = jax.random.uniform(jax.random.PRNGKey(11), (B, ACT), minval=-1, maxval=1)
_H = jax.random.normal(jax.random.PRNGKey(12), (2, B, 16))  # an EnsembleHead's input, one slice per member

NETWORKS = {  # name: (module of a dtype, inputs)
    "mlp": (lambda dt: MLP((32, 32), 3, dtype=dt), (_X,)),
    "mlp_layer_norm": (lambda dt: MLP((32, 32), 3, layer_norm=True, dtype=dt), (_X,)),
    "ensemble_trunk": (lambda dt: EnsembleTrunk((32, 32), 3, dtype=dt), (_X,)),
    "ensemble_trunk_layer_norm": (lambda dt: EnsembleTrunk((32, 32), 3, layer_norm=True, dtype=dt), (_X,)),
    "ensemble_head": (lambda dt: EnsembleHead(2, 3, dtype=dt), (_H,)),
    "critic": (lambda dt: Critic((32, 32), dtype=dt), (_X, _A)),
    "critic_layer_norm": (lambda dt: Critic((32, 32), layer_norm=True, dtype=dt), (_X, _A)),
    "twin_critic": (lambda dt: TwinCritic((32, 32), dtype=dt), (_X, _A)),
    "twin_critic_layer_norm": (lambda dt: TwinCritic((32, 32), layer_norm=True, dtype=dt), (_X, _A)),
    "gaussian_policy": (lambda dt: GaussianPolicy((32, 32), ACT, dtype=dt), (_X,)),
    "gaussian_policy_squashed": (lambda dt: GaussianPolicy((32, 32), ACT, squash=True, dtype=dt), (_X,)),
    "apaa_actor": (lambda dt: APAAActor((32, 32), ACT, dtype=dt), (_X,)),
    "apaa_actor_squashed": (lambda dt: APAAActor((32, 32), ACT, squash=True, dtype=dt), (_X,)),
    "deterministic_policy": (lambda dt: DeterministicPolicy((32, 32), ACT, dtype=dt), (_X,)),
}


@pytest.mark.parametrize("name", NETWORKS)
def test_a_bf16_network_outputs_float32_close_to_float32_but_not_equal(name):
    build, inputs = NETWORKS[name]
    f32, bf16 = build(jnp.float32), build(jnp.bfloat16)
    params = jax.jit(f32.init)(jax.random.PRNGKey(0), *inputs)
    # the same parameters, float32, whichever dtype the network computes in
    bf16_params = jax.jit(bf16.init)(jax.random.PRNGKey(0), *inputs)
    assert _dtypes(bf16_params) == {"float32"}
    assert jax.tree.structure(bf16_params) == jax.tree.structure(params)
    assert all(np.array_equal(a, b) for a, b in zip(jax.tree.leaves(params), jax.tree.leaves(bf16_params)))

    want = jax.tree.leaves(jax.jit(f32.apply)(params, *inputs))
    got = jax.tree.leaves(jax.jit(bf16.apply)(params, *inputs))
    assert len(got) == len(want)
    for i, (g, w) in enumerate(zip(got, want)):
        assert g.dtype == jnp.float32 and g.shape == w.shape, (name, i, g.dtype)
        g, w = np.asarray(g), np.asarray(w)
        error = np.max(np.abs(g - w))
        assert error <= RTOL * max(np.max(np.abs(w)), 1e-2), (name, i, error, np.max(np.abs(w)))
        assert not np.array_equal(g, w), (name, i)  # bf16 was used


# --------------------------------------------------------------------------- the compiled program


def _dots(text):
    """The operand and result types of every dot_general of a lowered program."""
    return [line.rsplit(" : ", 1)[-1] for line in text.splitlines() if "dot_general" in line]


@pytest.mark.parametrize("critic_cls", [Critic, TwinCritic])
def test_a_bf16_critics_matmuls_are_bf16_and_a_float32_ones_are_not(critic_cls):
    params = critic_cls((32, 32)).init(jax.random.PRNGKey(0), _X, _A)
    bf16_dots = _dots(jax.jit(critic_cls((32, 32), dtype=jnp.bfloat16).apply).lower(params, _X, _A).as_text())
    f32_text = jax.jit(critic_cls((32, 32)).apply).lower(params, _X, _A).as_text()
    # two hidden layers with bf16 results, then the output layer's bf16 operands with a float32 result
    assert len(bf16_dots) == 3, bf16_dots
    assert all(d.startswith("(tensor<") and d.count("xbf16>") == 3 for d in bf16_dots[:2]), bf16_dots
    assert bf16_dots[2].count("xbf16>") == 2 and bf16_dots[2].endswith("xf32>"), bf16_dots
    assert len(_dots(f32_text)) == 3 and "bf16" not in f32_text


def test_every_hidden_layer_matmul_of_a_bf16_update_is_bf16_forward_and_backward():
    """APAA's whole update, forward passes and gradients. The only float32 matmuls are the output
    layers' backward ones, each with the float32 cotangent of an output [members, B, out] as an operand
    (out: 1 for Q, Λ and Γ, ACT for the policy mean and scale; hidden 48 and ACT = 3 tell them apart)."""
    cfg, act = dataclasses.replace(BF16["apaa"], hidden_sizes=(48, 48)), 3
    state = jax.jit(apaa.init, static_argnums=(1, 2, 3))(jax.random.PRNGKey(0), OBS, act, cfg)
    batch = random_transitions(jax.random.PRNGKey(1), B, OBS, act)
    dots = _dots(jax.jit(apaa.update).lower(state, batch, jax.random.PRNGKey(2)).as_text())
    f32_dots = _dots(jax.jit(apaa.update).lower(state.replace(config=dataclasses.replace(cfg, compute_dtype="float32")),
                                                batch, jax.random.PRNGKey(2)).as_text())
    assert len(dots) == len(f32_dots)  # the same matmuls, no extra ones
    bf16 = [d for d in dots if "bf16" in d]
    assert len(bf16) >= 2 * len(dots) // 3, dots
    outputs = tuple(f"tensor<{m}x{B}x{out}xf32>" for m in (2, 4) for out in (1, act))
    assert all(d.startswith(outputs, 1) for d in dots if "bf16" not in d), dots


# --------------------------------------------------------------------------- learning


def test_apaa_in_bf16_learns_pendulum(tmp_path):
    """conftest.LEARN's run (three seeds from ``stable_seed("LEARN")``, 10,000 pendulum steps) of APAA in bf16,
    from the command line: the median final return beats LEARNED_RETURN = -600 (a random policy's evaluation
    scores about -1,220, a constant torque's at best about -960); float32's seeds ended at -213, -158, -525,
    bf16's at -214, -157, -783. Its own process at XLA's default optimisation level, as test_trainer's default
    run: a CPU has no bf16 matmul, so an update costs about 2.5x float32's at the suite's -O0, 2x at the default."""
    run_dir = tmp_path / "run"
    overrides = dict(LEARN, algo="apaa", checkpoint_every=0, run_dir=run_dir, **{"agent.compute_dtype": "bfloat16"})
    env = dict(os.environ, XLA_FLAGS=os.environ.get("XLA_FLAGS", "").replace("--xla_backend_optimization_level=0", ""))
    done = subprocess.run([sys.executable, "-m", "apaa_jax.train", *(f"{k}={v}" for k, v in overrides.items())],
                          env=env, capture_output=True, text=True, timeout=1800)
    assert done.returncode == 0, done.stderr[-3000:]
    assert yaml.safe_load((run_dir / "config.yaml").read_text())["agent"]["compute_dtype"] == "bfloat16"
    rows = [json.loads(line) for line in (run_dir / "metrics.jsonl").read_text().splitlines()]
    returns = [[round(x) for x in row["eval_return"]] for row in rows if "eval_return" in row]
    assert np.median(returns[-1]) > LEARNED_RETURN, returns
