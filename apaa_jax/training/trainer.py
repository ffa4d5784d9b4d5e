"""The collect-and-learn loop, on the device, as program builders.

Each builder takes the config, the env and the registered agent and returns a pure function
that ``jax.jit`` traces: ``init_fn`` (agents, empty buffers, fresh episodes), ``act_fn`` and
``store`` (the collection: act, then add the env step's transitions, and with ``buffer_bias`` offer
its states to the reservoir), ``learn_fn`` and ``advance_fn`` (the updates once warm-up is over,
``warmup_over``; then ``end_iteration``), ``iteration_fn`` (one vectorised env step with its
updates), ``epoch_fn`` (a ``lax.scan`` of ``iterations_per_epoch`` iterations, then
``summarise``), ``evaluate_fn`` (rollouts of the policy mean) and ``buffer_bias_fn`` (rollouts from
the reservoir's states, the paper's Fig. 5); the value-bias statistics of those rollouts are
``apaa_jax.training.value_bias``'s. The seed axis is vmapped inside each. ``build_trainer`` jits them for
one run into a frozen ``Trainer`` (what its run holds in memory: ``apaa_jax.training.memory``);
``apaa_jax.training.cohort`` and ``apaa_jax.studies.loop_variants`` (which ``benchmarks/bench_train.py``
times) compose other epochs from the same builders. The Python loop in ``apaa_jax.runs.loop`` only evaluates, logs and checkpoints between
epochs; both programs compile once per run (the carried state is type-stable and donated,
so the buffers are updated in place).
"""

from __future__ import annotations

import dataclasses
from typing import Any, Callable

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from apaa_jax.core import replay, reservoir
from apaa_jax.training import sharding
from apaa_jax.core.private_apis import jit_cache_size
from apaa_jax.training.compile_ahead import CompileAhead
from apaa_jax.agents import Agent, AgentState, get_agent
from apaa_jax.agents.common import observe, record_observations
from apaa_jax.config import TrainConfig
from apaa_jax.envs import EnvState, VectorEnv, make_env, strongly_typed
from apaa_jax.training.value_bias import buffer_value_bias, discount_horizon, masked_mean, value_bias

__all__ = ["TrainerState", "TrainerStateWithReservoir", "Trainer", "build_trainer", "init_fn", "sample_fn",
           "draw_batch_fn", "learn_fn", "act_fn", "store", "warmup_over", "skipped_metrics_fn", "end_iteration",
           "advance_fn", "iteration_fn", "summarise", "epoch_fn", "jit_epoch", "evaluate_fn", "eval_keys_fn",
           "policy_mean", "seed_keys", "rollout_policies", "buffer_rollout_fn", "buffer_bias_fn"]


@struct.dataclass
class TrainerState:
    """Everything the loop carries. Leading axes: [S] seeds; env states [S, E]."""

    agent: AgentState
    buffer: replay.ReplayBuffer
    env: EnvState
    key: jax.Array
    env_steps: jax.Array  # per seed, shared by all seeds


@struct.dataclass
class TrainerStateWithReservoir(TrainerState):
    """A ``TrainerState`` with each seed's ``apaa_jax.core.reservoir.Reservoir`` (``buffer_bias``), the pairs
    the buffer-state bias rolls out from. A subclass, not a field of ``TrainerState``, so that a run
    without it has ``TrainerState``'s own tree, the one a checkpoint of a run without ``buffer_bias`` holds
    (as ``envs.PooledEnvState`` does for the env state)."""

    reservoir: reservoir.Reservoir


# The loop key's counter that the reservoir's draws take (``fold_in``), which no split of the key reaches: the
# draws are apart from every training draw, and the loop's keys stay as they are (a run learns the same with
# the reservoir or without it).
RESERVOIR_STREAM = 0x7E5E7
# The evaluation key's counter of the buffer-state bias's rollouts, apart from ``evaluate_fn``'s keys.
BUFFER_BIAS_STREAM = 0xB1A5


def seed_keys(seed: int, num_seeds: int) -> jax.Array:
    """Seed index i uses PRNGKey(seed + i): a seed's run is the same alone or among others."""
    return jax.vmap(jax.random.PRNGKey)(jnp.arange(seed, seed + num_seeds, dtype=jnp.uint32))


# --------------------------------------------------------------------------- init


def init_fn(cfg: TrainConfig, env: VectorEnv, agent: Agent, mesh: jax.sharding.Mesh) -> Callable[[], TrainerState]:
    """``init() -> TrainerState``: agents, empty buffers and fresh episodes for every seed."""
    def init() -> TrainerState:
        keys = seed_keys(cfg.seed, cfg.num_seeds)
        split = jax.vmap(lambda k: jax.random.split(k, 3))(keys)
        k_agent, k_env, k_loop = split[:, 0], split[:, 1], split[:, 2]
        env_keys = jax.vmap(lambda k: jax.random.split(k, cfg.num_envs))(k_env)
        # the keys typed as the epoch sees them (seed-sharded), so its auto-reset reuses this reset's trace
        env_keys = jax.lax.with_sharding_constraint(env_keys, sharding.seed_sharding(mesh))
        episodes = env.reset(env_keys)
        obs_size = episodes.sim.obs.shape[-1]  # static: read off this reset, no trace of its own
        agents = jax.vmap(lambda k: agent.init(k, obs_size, env.action_size, cfg.agent))(k_agent)
        buffer = jax.vmap(lambda _: replay.init_buffer(cfg.buffer_size, obs_size, env.action_size))(k_agent)
        parts = dict(agent=agents, buffer=buffer, env=episodes, key=k_loop, env_steps=jnp.zeros((), jnp.int32))
        if not cfg.buffer_bias:
            return strongly_typed(TrainerState(**parts))
        spec = reservoir.packing(episodes.sim, 2)
        held = jax.vmap(lambda _: reservoir.init(spec, cfg.buffer_bias_states, env.action_size))(k_agent)
        return strongly_typed(TrainerStateWithReservoir(**parts, reservoir=held))

    return init


# --------------------------------------------------------------------------- learn


def sample_fn(cfg: TrainConfig) -> Callable:
    """``sample(buffer, key) -> batch``: one seed's batch of ``batch_size`` transitions: one-step, or
    with ``n_step`` > 1 the n-step returns of ``replay.sample_n_step`` along each env's slots
    (``num_envs`` apart)."""
    def sample(buffer: replay.ReplayBuffer, key: jax.Array):
        if cfg.n_step == 1:
            return replay.sample(buffer, key, cfg.batch_size)
        return replay.sample_n_step(buffer, key, cfg.batch_size, cfg.n_step, cfg.num_envs, cfg.agent.discount)

    return sample


def draw_batch_fn(cfg: TrainConfig) -> Callable:
    """``draw_batch(agent, buffer, keys) -> batch``: one gradient iteration's batch [S, B] for every
    seed (``keys`` [S], that iteration's), observations as the learner sees them (``observe``)."""
    sample = sample_fn(cfg)

    def draw_batch(agents: AgentState, buffer: replay.ReplayBuffer, keys: jax.Array):
        k_sample = jax.vmap(lambda k: jax.random.fold_in(k, 1))(keys)
        batch = jax.vmap(sample)(buffer, k_sample)
        return jax.vmap(lambda a, b: b.replace(obs=observe(a, b.obs), next_obs=observe(a, b.next_obs)))(agents, batch)

    return draw_batch


def learn_fn(cfg: TrainConfig, agent: Agent) -> Callable:
    """``learn(agents, buffer, key) -> (agents, mean metrics)``: ``updates_per_step`` gradient
    iterations of ``agent.update`` for every seed.

    Each iteration draws its own batch inside the scan. Drawing all of them before the scan
    (Brax SAC's way, one gather per leaf) gives the same results but is slower (BENCHMARKS.md):
    it writes the batches out, where a gather in the iteration feeds the first layer directly.
    """
    draw_batch = draw_batch_fn(cfg)

    def learn(agents: AgentState, buffer: replay.ReplayBuffer, key: jax.Array):
        keys = jnp.swapaxes(jax.vmap(lambda k: jax.random.split(k, cfg.updates_per_step))(key), 0, 1)  # [U, S]

        def one_update(agents, keys):
            return jax.vmap(agent.update)(agents, draw_batch(agents, buffer, keys), keys)

        agents, metrics = jax.lax.scan(one_update, agents, keys)
        return agents, jax.tree.map(lambda m: jnp.mean(m, axis=0), metrics)

    return learn


# --------------------------------------------------------------------------- one iteration


def act_fn(cfg: TrainConfig, env: VectorEnv, agent: Agent) -> Callable:
    """``act(state) -> (agents, actions, keys)``, the first half of an iteration: every seed's
    actions [S, E, A] for its envs' current observations (uniform random during warm-up), the
    agents with the observations recorded, and the keys ``advance`` takes."""
    def act(state: TrainerState):
        keys = jax.vmap(lambda k: jax.random.split(k, 4))(state.key)
        k_next, k_act, k_random, k_update = (keys[:, i] for i in range(4))

        obs = state.env.sim.obs
        agents = jax.vmap(record_observations)(state.agent, obs)  # identity unless normalize_observations
        policy_action = jax.vmap(lambda a, o, k: agent.act(a, observe(a, o), k, False))(agents, obs, k_act)
        random_action = jax.vmap(lambda k: jax.random.uniform(k, obs.shape[1:2] + (env.action_size,),
                                                               minval=-1.0, maxval=1.0))(k_random)
        warm = state.env_steps < cfg.warmup_steps
        return agents, jnp.where(warm, random_action, policy_action), (k_next, k_update)

    return act


def store(state: TrainerState, transition) -> TrainerState:
    """``state`` with every seed's transitions [S, E] added to its buffer and, with a reservoir, the
    states they start from (``state.env``, before the step) offered to it with the actions taken
    (``reservoir.add``; its draws from ``state.key``'s ``RESERVOIR_STREAM``)."""
    state = state.replace(buffer=jax.vmap(replay.add)(state.buffer, transition))
    if not isinstance(state, TrainerStateWithReservoir):
        return state
    spec = reservoir.packing(state.env.sim, 2)
    keys = jax.vmap(lambda k: jax.random.fold_in(k, RESERVOIR_STREAM))(state.key)
    held = jax.vmap(lambda r, sim, a, k: reservoir.add(r, spec, sim, a, k))(
        state.reservoir, state.env.sim, transition.action, keys)
    return state.replace(reservoir=held)


def warmup_over(cfg: TrainConfig, state: TrainerState) -> jax.Array:
    """Whether the iteration that starts from ``state`` learns: the env steps after it reach
    ``warmup_steps``."""
    return state.env_steps + cfg.num_envs >= cfg.warmup_steps


def skipped_metrics_fn(cfg: TrainConfig, agent: Agent) -> Callable:
    """``skipped_metrics(state) -> metrics``: zeros shaped as ``learn_fn``'s metrics, an iteration's
    during warm-up (the shapes from ``jax.eval_shape``: no update runs)."""
    sample = sample_fn(cfg)

    def skipped_metrics(state: TrainerState) -> dict[str, Any]:
        batch = jax.eval_shape(lambda b: jax.vmap(lambda x: sample(x, jax.random.PRNGKey(0)))(b), state.buffer)
        _, metrics = jax.eval_shape(jax.vmap(agent.update), state.agent, batch, state.key)
        return jax.tree.map(lambda s: jnp.zeros(s.shape, s.dtype), metrics)

    return skipped_metrics


def end_iteration(cfg: TrainConfig, state: TrainerState, agents: AgentState, metrics: dict[str, Any],
                  env_state: EnvState, info, next_key: jax.Array) -> tuple[TrainerState, dict[str, Any]]:
    """``(state, outputs)`` at the end of an iteration: ``state`` with the learned ``agents``, the new
    env states, key and env-step counter; the outputs ``summarise`` reduces (the update's
    ``metrics``, whether it learned, the finished episodes and their returns)."""
    finished = jnp.logical_or(info.terminal, info.truncated)
    out = dict(
        metrics=metrics,
        learning=warmup_over(cfg, state),
        episodes=jnp.sum(finished, axis=1),
        episode_return_sum=jnp.sum(jnp.where(finished, info.episode_return, 0.0), axis=1),
    )
    return state.replace(agent=agents, env=env_state, key=next_key, env_steps=state.env_steps + cfg.num_envs), out


def advance_fn(cfg: TrainConfig, agent: Agent) -> Callable:
    """``advance(state, agents, env_state, info, keys) -> (state, outputs)``: an iteration's
    learning, once its transitions are in ``state.buffer`` (or left out of it: then it learns from
    the buffer as it is): once warm-up is over (``warmup_over``), ``updates_per_step`` gradient
    iterations (``learn_fn``), else the agents as they are and zero metrics (``skipped_metrics_fn``);
    then ``end_iteration``.

    A ``lax.cond`` picks the branch, so no update runs during warm-up (on a GPU the host reads the
    predicate: ``benchmarks/bench_train.py --parts conds`` times it against computing both and
    selecting, an advance it composes from the same pieces)."""
    learn, skipped_metrics = learn_fn(cfg, agent), skipped_metrics_fn(cfg, agent)

    def advance(state: TrainerState, agents: AgentState, env_state: EnvState, info, keys):
        k_next, k_update = keys
        skipped = skipped_metrics(state)
        agents, metrics = jax.lax.cond(warmup_over(cfg, state), lambda: learn(agents, state.buffer, k_update),
                                       lambda: (agents, skipped))
        return end_iteration(cfg, state, agents, metrics, env_state, info, k_next)

    return advance


def iteration_fn(cfg: TrainConfig, env: VectorEnv, agent: Agent) -> Callable:
    """``iteration(state, _) -> (state, outputs)``, one scanned step of the epoch: ``act_fn``, the
    env step (``env.step``), ``store``, ``advance_fn``."""
    act, advance = act_fn(cfg, env, agent), advance_fn(cfg, agent)

    def iteration(state: TrainerState, _):
        agents, action, keys = act(state)
        env_state, transition, info = env.step(state.env, action)
        return advance(store(state, transition), agents, env_state, info, keys)

    return iteration


# --------------------------------------------------------------------------- one epoch


def summarise(state: TrainerState, out: dict[str, jax.Array]) -> dict[str, jax.Array]:
    """Per-seed epoch summaries from the stacked per-iteration outputs of ``advance_fn``: each metric
    the update returns (its mean over the learning iterations), the finished episodes and their mean
    return, the learning iterations, and whether every parameter is finite."""
    weight = out["learning"].astype(jnp.float32)
    n_learn = jnp.maximum(jnp.sum(weight), 1.0)
    summary = {name: jnp.einsum("t,t...->...", weight, m) / n_learn for name, m in out["metrics"].items()}
    episodes = jnp.sum(out["episodes"], axis=0)
    summary["train_episodes"] = episodes
    summary["train_return"] = jnp.sum(out["episode_return_sum"], axis=0) / jnp.maximum(episodes, 1)
    summary["learning_iterations"] = jnp.sum(out["learning"].astype(jnp.int32))
    summary["params_finite"] = jax.vmap(
        lambda a: jnp.all(jnp.stack([jnp.all(jnp.isfinite(x)) for x in jax.tree.leaves(
            (a.actor_params, a.critic_params, a.extra_params))])))(state.agent)
    return summary


def epoch_fn(iteration: Callable, length: int, summarise: Callable = summarise) -> Callable:
    """``epoch(state) -> (state, summary)``: ``length`` scanned ``iteration``s, then ``summarise(state,
    stacked outputs)``. The state may be any tree the iteration carries (a cohort's tuple)."""
    def run_epoch(state):
        state, out = jax.lax.scan(iteration, state, None, length=length)
        return state, summarise(state, out)

    return run_epoch


def jit_epoch(epoch: Callable, state_sharding: Any, mesh: jax.sharding.Mesh) -> Callable:
    """``epoch`` jitted as a run's epoch program: the state donated (updated in place) and placed by
    ``state_sharding``, the summaries replicated."""
    return jax.jit(epoch, donate_argnums=0, in_shardings=(state_sharding,),
                   out_shardings=(state_sharding, sharding.replicated(mesh)))


# --------------------------------------------------------------------------- evaluation


def policy_mean(agent: Agent, agents: AgentState, obs: jax.Array) -> jax.Array:
    """The deterministic action (the policy mean) of one seed's state ``agents`` for ``obs``
    [N, obs_size]: what evaluation, saved policies and rendering act with."""
    return agent.act(agents, observe(agents, obs), jax.random.PRNGKey(0), True)


def evaluate_fn(cfg: TrainConfig, env: VectorEnv, agent: Agent) -> Callable:
    """``evaluate(agents, key) -> dict``: ``eval_episodes`` rollouts per seed with the policy mean,
    all in parallel.

    Returns per-seed mean undiscounted returns [S], every episode's return [S, N], and the hard
    and soft value bias of the rollouts (``value_bias.value_bias``), the soft return adding the algorithm's
    entropy term (``entropy_bonus``, one sample per state, keys apart from the rollout's; zero for
    an algorithm without one).
    """
    n, length = cfg.eval_episodes, env.episode_length

    def evaluate(agents: AgentState, key: jax.Array) -> dict[str, jax.Array]:
        env_keys = jax.vmap(lambda k: jax.random.split(k, n))(key)
        env_state = env.reset(env_keys, pool=False)
        entropy_bonus = getattr(agent, "entropy_bonus", None)
        bonus_keys = jax.vmap(lambda k: jax.random.fold_in(k, 0xB0))(key)  # [S]; the rollout keeps env_keys

        def step(carry, t):
            env_state, alive = carry
            obs = env_state.sim.obs
            action = jax.vmap(lambda a, o: policy_mean(agent, a, o))(agents, obs)
            q = jax.vmap(lambda a, o, u: agent.q_value(a, observe(a, o), u))(agents, obs, action)
            bonus = (jax.vmap(lambda a, o, k: entropy_bonus(a, observe(a, o), jax.random.fold_in(k, t)))(
                agents, obs, bonus_keys) if entropy_bonus else jnp.zeros_like(q))
            env_state, transition, info = env.step(env_state, action, auto_reset=False)
            record = dict(reward=transition.reward * alive, q=q, alive=alive, terminal=info.terminal & alive,
                          bonus=bonus)
            alive = alive & ~(info.terminal | info.truncated)
            return (env_state, alive), record

        alive0 = jnp.ones(env_keys.shape[:2], bool)
        _, rec = jax.lax.scan(step, (env_state, alive0), jnp.arange(length))
        returns = jnp.sum(rec["reward"], axis=0)  # [S, N]
        return dict(eval_return=jnp.mean(returns, axis=1), episode_returns=returns,
                    **value_bias(rec["q"], rec["reward"], rec["terminal"], rec["alive"], rec["bonus"],
                                 cfg.agent.discount))

    return evaluate


def rollout_policies(agent: Agent) -> tuple[str, ...]:
    """The policies the buffer-state bias rolls out: the mean, and for a learner with ``sample_action`` a sample."""
    return ("mean", "sampled") if callable(getattr(agent, "sample_action", None)) else ("mean",)


def buffer_rollout_fn(cfg: TrainConfig, env: VectorEnv, agent: Agent) -> Callable:
    """``rollout(agents, starts, first_action, key) -> records``: from every start, one rollout per
    policy of ``rollout_policies``, all side by side.

    ``starts`` are simulator states [S, K, ...] (``env.sim``), ``first_action`` [S, K, A] the action
    each rollout takes first; after it each follows the current policy: its mean (``policy_mean``)
    or, second, a sample of it (the learner's ``sample_action``, clipped to [−1, 1] as collection
    clips). h = ⌈log 0.01 / log γ⌉ steps (γ^h < 0.01), with no time limit (the critic bootstraps at
    one, so it values the return past it) and no reset: a terminated rollout is masked from then on,
    and the loop ends early once all are.
    ``key`` [S]: policy i's step t draws with ``fold_in(fold_in(key, i), t)``.

    Records [h, S, P·K], policy i's rollouts at [..., i·K:(i + 1)·K]: ``reward`` (zero once over),
    ``terminal``, ``alive`` and ``bonus``, the entropy term (``entropy_bonus``; zeros without one) of
    each step's state, drawn with the step's key: for the sampled policy −w(s)·log π(a|s) of the very
    action it takes, for the mean one of a draw of its own.
    """
    horizon = discount_horizon(cfg.agent.discount)
    policies = rollout_policies(agent)
    sample_action, entropy_bonus = getattr(agent, "sample_action", None), getattr(agent, "entropy_bonus", None)

    def rollout(agents: AgentState, starts: Any, first_action: jax.Array, key: jax.Array) -> dict[str, jax.Array]:
        seeds, k = first_action.shape[:2]
        batch = (seeds, k * len(policies))
        sims = jax.tree.map(lambda x: jnp.concatenate([x] * len(policies), axis=1), starts)
        env_state = EnvState(sims, jnp.zeros(batch, jnp.int32), jnp.zeros(batch, jnp.float32),
                             jnp.zeros((*batch, 2), jnp.uint32))  # time and key unread: no time limit, no reset
        first = jnp.concatenate([first_action] * len(policies), axis=1)
        policy_keys = [jax.vmap(lambda x: jax.random.fold_in(x, i))(key) for i in range(len(policies))]

        def step(carry):
            t, env_state, alive, records = carry
            actions, bonuses = [], []
            for i, policy in enumerate(policies):
                obs = env_state.sim.obs[:, i * k:(i + 1) * k]
                keys = jax.vmap(lambda x: jax.random.fold_in(x, t))(policy_keys[i])
                if policy == "mean":
                    action = jax.vmap(lambda a, o: policy_mean(agent, a, o))(agents, obs)
                else:
                    action = jnp.clip(jax.vmap(lambda a, o, x: sample_action(a, observe(a, o), x))(agents, obs, keys),
                                      -1.0, 1.0)
                actions.append(action)
                bonuses.append(jax.vmap(lambda a, o, x: entropy_bonus(a, observe(a, o), x))(agents, obs, keys)
                               if entropy_bonus else jnp.zeros(obs.shape[:2], jnp.float32))
            action = jnp.where(t == 0, first, jnp.concatenate(actions, axis=1))
            env_state, transition, info = env.step(env_state, action, auto_reset=False)
            record = dict(reward=jnp.where(alive, transition.reward, 0.0), terminal=info.terminal & alive,
                          alive=alive, bonus=jnp.concatenate(bonuses, axis=1))
            records = {name: records[name].at[t].set(value) for name, value in record.items()}
            return t + 1, env_state, alive & ~info.terminal, records

        # a while loop, not a scan: it stops once every rollout has terminated (a falling hopper's early on),
        # the records of the steps it skips left as a terminated rollout's are (zero, not alive)
        records = dict(reward=jnp.zeros((horizon, *batch), jnp.float32), terminal=jnp.zeros((horizon, *batch), bool),
                       alive=jnp.zeros((horizon, *batch), bool), bonus=jnp.zeros((horizon, *batch), jnp.float32))
        carry = (jnp.zeros((), jnp.int32), env_state, jnp.ones(batch, bool), records)
        return jax.lax.while_loop(lambda c: (c[0] < horizon) & jnp.any(c[2]), step, carry)[3]

    return rollout


def buffer_bias_fn(cfg: TrainConfig, env: VectorEnv, agent: Agent, spec: reservoir.Packing) -> Callable:
    """``buffer_bias(agents, reservoirs, key) -> dict``: the buffer-state value bias, the paper's Fig. 5
    (docs/algorithm.md#value-bias), from every seed's reservoir of (state, action) pairs (``spec`` its
    states' ``reservoir.Packing``): the learner's Q(s, a) (``q_value``) against the discounted return
    G_0 of ``buffer_rollout_fn``'s rollouts from (s, a) (``value_bias.buffer_value_bias``).

    Returns per seed [S]: ``states`` (the pairs held),
    ``q`` (their mean Q), ``q1`` and ``q2`` (each critic's mean, for a learner with two:
    ``critic_q_values``), and for the policy mean ``return``, ``bias``, ``bias_std``, ``bias_soft``,
    and the same with ``_sampled`` after ``return`` and ``bias`` for a sample of the policy, where
    the learner has one (``sample_action``).
    """
    rollout, policies = buffer_rollout_fn(cfg, env, agent), rollout_policies(agent)
    critic_q_values = getattr(agent, "critic_q_values", None)

    def buffer_bias(agents: AgentState, reservoirs: reservoir.Reservoir, key: jax.Array) -> dict[str, jax.Array]:
        starts, action = reservoir.unpack(spec, reservoirs.states), reservoirs.action  # [S, K, ...]
        held = jax.vmap(reservoir.held)(reservoirs)
        k = held.shape[1]
        q = jax.vmap(lambda a, o, u: agent.q_value(a, observe(a, o), u))(agents, starts.obs, action)
        out = dict(states=jnp.sum(held, axis=1), q=masked_mean(q, held, 1))
        if critic_q_values is not None:
            each = jax.vmap(lambda a, o, u: critic_q_values(a, observe(a, o), u))(agents, starts.obs, action)
            if len(each) == 2:
                out.update(q1=masked_mean(each[0], held, 1), q2=masked_mean(each[1], held, 1))
        records = rollout(agents, starts, action, jax.vmap(lambda x: jax.random.fold_in(x, BUFFER_BIAS_STREAM))(key))
        for i, policy in enumerate(policies):
            part = {name: x[:, :, i * k:(i + 1) * k] for name, x in records.items()}
            stats = buffer_value_bias(q, part["reward"], part["terminal"], part["alive"], part["bonus"], held,
                                      cfg.agent.discount)
            suffix = "" if policy == "mean" else f"_{policy}"
            out.update({f"return{suffix}": stats["return"], f"bias{suffix}": stats["bias"],
                        f"bias{suffix}_std": stats["bias_std"], f"bias{suffix}_soft": stats["bias_soft"]})
        return out

    return buffer_bias


def eval_keys_fn(cfg: TrainConfig) -> Callable:
    """``eval_keys(epoch) -> keys [S]``: the evaluation keys per seed for the evaluation after
    ``epoch``, independent of the loop's keys."""
    def eval_keys(epoch: jax.Array) -> jax.Array:
        base = seed_keys(cfg.seed, cfg.num_seeds)
        return jax.vmap(lambda k: jax.random.fold_in(jax.random.fold_in(k, 0x5EED), epoch))(base)

    return eval_keys


# --------------------------------------------------------------------------- one run's programs


@dataclasses.dataclass(frozen=True, eq=False)
class Trainer:
    """One run's jitted programs and what they are built from (``build_trainer``); nothing changes after.

    ``init() -> state``, ``run_epoch(state) -> (state, summary)`` (``epoch_fn`` of ``iteration_fn``,
    the state donated) and ``evaluate(agents, eval_keys(epoch)) -> dict`` (``evaluate_fn``). The
    seed axis of every carried array is sharded over ``mesh`` (``apaa_jax.training.sharding``): the programs
    are single SPMD programs whatever the device count, taking and returning seed-sharded states and
    returning their summaries replicated. ``buffer_bias(agents, reservoirs, eval_keys(epoch)) -> dict``
    (``buffer_bias_fn``) is there with ``cfg.buffer_bias``, else None; ``evaluation`` runs both.
    ``abstract_state`` is the state's shapes, dtypes and shardings without allocating it (what
    checkpoints restore into); ``obs_size`` the env's observation length, read off init's trace.
    """

    cfg: TrainConfig
    env: VectorEnv
    agent: Agent
    mesh: jax.sharding.Mesh
    state_sharding: Any
    abstract_state: TrainerState
    abstract_eval_keys: jax.Array
    obs_size: int
    init: Callable
    run_epoch: Callable
    evaluate: Callable
    eval_keys_program: Callable
    buffer_bias: Callable | None = None

    def eval_keys(self, epoch: int) -> jax.Array:
        """Evaluation keys per seed for the evaluation after ``epoch`` (``eval_keys_fn``)."""
        return self.eval_keys_program(np.int32(epoch))

    @property
    def evaluation_programs(self) -> tuple[str, ...]:
        """The programs of an evaluation (``evaluation``): ``evaluate``, and ``buffer_bias`` where the run has it."""
        return ("evaluate",) + (("buffer_bias",) if self.buffer_bias is not None else ())

    def evaluation(self, state: TrainerState, epoch: int) -> dict[str, jax.Array]:
        """The evaluation of ``state`` after ``epoch``, on the device: ``evaluate``'s outputs and, with
        ``buffer_bias``, the buffer-state bias's (``buffer_bias_fn``) under ``buffer_bias``; the same keys
        for both."""
        keys = self.eval_keys(epoch)
        out = dict(self.evaluate(state.agent, keys))
        if self.buffer_bias is not None:
            out["buffer_bias"] = self.buffer_bias(state.agent, state.reservoir, keys)
        return out

    def policy_mean(self, agents: AgentState, obs: jax.Array) -> jax.Array:
        """One seed's policy mean for ``obs`` (``policy_mean`` of this run's agent)."""
        return policy_mean(self.agent, agents, obs)

    def compile_ahead(self, ahead: CompileAhead, *programs: str, prefix: str = "") -> None:
        """Start compiling ``programs`` (of ``init``, ``run_epoch``, ``evaluate``, ``buffer_bias``) on
        ``ahead``'s threads from the abstract state (``apaa_jax.training.compile_ahead``); a call to one must
        first ``ahead.wait(prefix + name)``."""
        state = self.abstract_state
        args = {"init": (), "run_epoch": (state,), "evaluate": (state.agent, self.abstract_eval_keys)}
        if self.buffer_bias is not None:
            args["buffer_bias"] = (state.agent, state.reservoir, self.abstract_eval_keys)
        for name in programs:
            ahead.submit(prefix + name, getattr(self, name), *args[name])

    @property
    def trace_counts(self) -> dict[str, int]:
        """The programs jax holds for ``run_epoch``, ``evaluate`` (and ``buffer_bias``, where the run has
        it), each its jitted function's cache entries: one per distinct argument signature, so a
        retrace adds one."""
        return {name: jit_cache_size(getattr(self, name)) for name in ("run_epoch", *self.evaluation_programs)}

    @property
    def num_devices(self) -> int:
        return self.mesh.size


def build_trainer(cfg: TrainConfig, env: VectorEnv | None = None) -> Trainer:
    """``cfg``'s programs, jitted with the seed axis sharded over its devices; ``env`` (built from
    ``cfg`` unless given) is the task they step. Init is traced once here for its shapes, and its
    jitted program reuses that trace."""
    env = env or make_env(cfg.env, cfg.episode_length, cfg.ls_iterations, cfg.start_pool, cfg.physics)
    agent = get_agent(cfg.algo)
    mesh = sharding.seed_mesh(cfg.num_seeds, cfg.devices)
    init = init_fn(cfg, env, agent, mesh)
    shapes = jax.eval_shape(init)  # traced once; checkpoints restore into it
    state_sharding = sharding.state_shardings(mesh, shapes)
    seeds, copy = sharding.seed_sharding(mesh), sharding.replicated(mesh)
    eval_keys = eval_keys_fn(cfg)
    buffer_bias = None
    if cfg.buffer_bias:
        buffer_bias = jax.jit(buffer_bias_fn(cfg, env, agent, reservoir.packing(shapes.env.sim, 2)),
                              in_shardings=(state_sharding.agent, state_sharding.reservoir, seeds), out_shardings=copy)
    return Trainer(
        cfg=cfg, env=env, agent=agent, mesh=mesh, state_sharding=state_sharding,
        abstract_state=sharding.with_sharding(shapes, state_sharding),
        abstract_eval_keys=sharding.with_sharding(jax.eval_shape(eval_keys, np.int32(0)), seeds),
        obs_size=int(shapes.env.sim.obs.shape[-1]),
        init=jax.jit(init, out_shardings=state_sharding),
        run_epoch=jit_epoch(epoch_fn(iteration_fn(cfg, env, agent), cfg.iterations_per_epoch), state_sharding, mesh),
        evaluate=jax.jit(evaluate_fn(cfg, env, agent), in_shardings=(state_sharding.agent, seeds), out_shardings=copy),
        eval_keys_program=jax.jit(eval_keys, out_shardings=seeds), buffer_bias=buffer_bias)
