"""Training-loop throughput on one device: the collect-and-learn epoch against the bare update.

Parts (run all by default, in one process, same card):
  paper    10 seeds x 1 env, UTD 1, batch 256 (the paper protocol): env steps/s per seed, and
           its ratio to the bare update (benchmarks/bench_update.py) measured here too.
  collect  the paper protocol's collection alone (act, env step, store; no update).
           Both take the ``paper`` preset's env settings (hopper's and walker2d's MJX
           line-search cap, ``ls_iterations``) under the values above.
  fast     1 seed, 128 envs, 32 updates per vectorised step, batch 512 (Brax SAC's humanoid
           settings, see benchmarks/peer_brax_sac.py): steady env steps/s, for each of
           ``--fast-algos`` (APAA and our SAC: the same loop, SAC's smaller update).
  seeds    the paper protocol with 1, 10, 30, 60 seeds (``--seed-counts``), sharded over
           all visible devices (``--devices 0`` pins one):
           env steps/s per seed and in total, and device memory in use; 200k-transition
           buffers (60 seeds x 1M humanoid transitions would not fit 80 GB; the buffer size
           does not change the step time).
  cohort   the paper protocol's cells of one env for ``--cohort-algos`` (default APAA and SAC),
           each alone and then all in one cohort (``apaa_jax.training.cohort.build_cohort``) (one env batch, one update
           per algorithm): env steps/s per seed of each, and the cohort's speed-up over running
           the cells one after the other.
  profile  where a vectorised step of the ``fast`` loop goes, for each of ``--fast-algos``
           (issue 9's profile): the whole step; the collection alone (act, env step, store);
           learning alone (draw the batches + ``updates_per_step`` updates, on the filled
           buffer); the updates alone on one fixed batch; sampling is learning minus updates.
           Also one evaluation's seconds and the device kernels one update compiles to (the
           HLO instructions that launch work), which says whether an update is launch-bound.
           It compiles five programs per algorithm: give it several minutes per algorithm on a
           GPU, or run one algorithm per call.
  conds    APAA's ``fast`` loop, then the ``paper`` one (200k buffers), each as it is and with
           its two ``cond``s per step (auto-reset when any env is done, ``VectorEnv.auto_reset``;
           learning once warm-up is over, ``trainer.advance_fn``) replaced by computing both
           branches and selecting: on a GPU the host reads a cond's predicate, which a select does
           not need, at the price of a reset every step (and updates during warm-up). Run it also under
           ``XLA_FLAGS=--xla_gpu_enable_command_buffer=...,WHILE,CONDITIONAL`` (the flags are in
           each row), which moves loops and conds into CUDA graphs instead.
  overlap  APAA's ``fast`` loop, then the ``paper`` one, with selects for the conds (as ``conds``),
           then with each step's env step and updates independent (the updates learn from the
           buffer before the step's transitions: replay one step behind), and with
           ``--overlap-stream`` with the env step also on a second GPU stream (``compute_on``,
           ``gpu_stream:1``), which is what would let the two run at once: up to the shorter
           of collection and learning per step. In jax 0.11.2 XLA aborts compiling that loop.
  regime   the fast settings as ``--set`` changes them (a loop shape, e.g. the throughput preset's), for
           each of ``--fast-algos`` at each of ``--seed-counts`` seeds in one program: steady env steps/s
           per seed and in total, ms per vectorised step and of its collection alone, the update's
           share of the step, device memory.
  trace    a fresh subprocess: the host-side seconds of a launch that no compile cache removes
           (build the task and the trainer, trace and lower init, an epoch and an evaluation;
           nothing compiled), fast settings. Runs on a CPU as on a GPU.
  compile  the same, and the lowered epoch compiled too with no persistent cache: XLA's seconds
           for the launch's longest compile and its HLO text's size (``--set start_pool=8`` shows
           what the simulator's reset in the epoch costs; slow: tens of seconds a row).
  startup  a fresh subprocess: seconds from its launch to the end of the first gradient
           update, fast settings with 8,192 warm-up steps (Brax SAC's min replay), with an
           empty and then a filled persistent compilation cache (what the CLI uses); for each
           of ``--startup-modes``: ``serial`` compiles init, runs it, then compiles the epoch;
           ``ahead`` launches as the CLI does (``apaa_jax.training.compile_ahead``: init, the epoch and
           the evaluation compiled at once on worker threads).

``--set key=value ...`` overrides the fast settings in every part that uses them (fast, profile, compile,
trace, startup, and their child processes), e.g. ``--set start_pool=8``; the rows record it. The fast
settings are Brax SAC's loop shape with fresh resets per episode; the ``fast`` preset's humanoid also
starts episodes from a pool (``start_pool: 8``), so a launch of ``preset=fast env=humanoid`` is
``--parts startup --set start_pool=8`` (BENCHMARKS.md).

    python benchmarks/bench_train.py --env humanoid --out train.json
"""

from __future__ import annotations

import argparse
import dataclasses
import gc
import json
import os
import subprocess
import sys
import tempfile
import threading
import time

import jax

from apaa_jax.config import build_config
from apaa_jax.core.private_apis import jit_cache_size
from apaa_jax.studies.loop_variants import Loop, kernel_count, overlap_collection, select_instead_of_conds
from apaa_jax.training.trainer import Trainer, build_trainer, draw_batch_fn, learn_fn

sys.path.insert(0, os.path.dirname(__file__))
from bench_update import bench_update  # noqa: E402
from record import OUT_HELP, out_path, provenance  # noqa: E402


def _timed(run_epoch, state, epochs: int):
    """The first call of ``run_epoch`` (its compile included), then the best of ``epochs`` more;
    returns (last state, last summary, first seconds, best seconds)."""
    t0 = time.perf_counter()
    state, summary = run_epoch(state)
    jax.block_until_ready(summary)
    first = time.perf_counter() - t0
    best = float("inf")
    for _ in range(epochs):
        t0 = time.perf_counter()
        state, summary = run_epoch(state)
        jax.block_until_ready(summary)
        best = min(best, time.perf_counter() - t0)
    return state, summary, first, best


def time_epochs(cfg, epochs: int = 2, require_learning: bool = True, loop: "Trainer | Loop | None" = None) -> dict:
    """First epoch (compile + warm-up) then ``epochs`` timed steady epochs of ``loop`` (its ``init`` and
    ``run_epoch``; default ``build_trainer(cfg)``'s); env steps/s per seed."""
    loop = loop or build_trainer(cfg)
    state, summary, first, best = _timed(loop.run_epoch, loop.init(), epochs)
    assert jit_cache_size(loop.run_epoch) == 1, "the timed epoch was traced more than once"
    if require_learning:
        assert int(summary["learning_iterations"]) == cfg.iterations_per_epoch, "timed epochs must all learn"
    steps = cfg.steps_per_epoch
    return dict(first_epoch_s=round(first, 2), epoch_s=best, env_steps_per_s=steps / best,
                total_env_steps_per_s=steps * cfg.num_seeds / best,
                updates_per_s=cfg.iterations_per_epoch * cfg.updates_per_step / best,
                learning_iterations=int(summary["learning_iterations"]))


def paper_config(env: str, iterations: int, buffer_size: int = 1_000_000):
    return build_config(dict(preset="paper", env=env, algo="apaa", num_seeds=10, num_envs=1, updates_per_step=1,
                             batch_size=256, buffer_size=buffer_size, warmup_steps=256, eval_every=iterations))


def part_paper(env: str, iterations: int) -> dict:
    cfg = paper_config(env, iterations)
    train = time_epochs(cfg)
    trainer = build_trainer(cfg)
    bare = bench_update(10, iterations, obs_size=trainer.obs_size, action_size=trainer.env.action_size)
    return dict(part="paper", env=env, xla_flags=os.environ.get("XLA_FLAGS", ""), **train,
                bare_updates_per_s=bare["updates_per_s"],
                ratio_to_bare=train["env_steps_per_s"] / bare["updates_per_s"])


def _paper_cell(env: str, algo: str, iterations: int):
    return build_config(dict(preset="paper", env=env, algo=algo, num_seeds=10, buffer_size=200_000,
                             warmup_steps=256, eval_every=iterations, **{"agent.squash": True}))


def part_cohort(env: str, iterations: int, algos: list[str]):
    """Each cell alone, then all cells as one cohort; the cohort's epoch against the sum of theirs."""
    from apaa_jax.training.cohort import build_cohort

    cfgs = [_paper_cell(env, algo, iterations) for algo in algos]
    rows = []
    for cfg in cfgs:
        rows.append(dict(part="cohort", env=env, algo=cfg.algo, alone=True, **time_epochs(cfg)))
        yield rows[-1]
    gc.collect()
    cohort = build_cohort(cfgs)
    _, summaries, first, best = _timed(cohort.run_epoch, cohort.init(), 2)
    assert cohort.trace_counts["run_epoch"] == 1
    assert all(int(s["learning_iterations"]) == iterations for s in summaries), "timed epochs must all learn"
    sequential = sum(r["epoch_s"] for r in rows)
    yield dict(part="cohort", env=env, algo="+".join(algos), alone=False, first_epoch_s=round(first, 2),
               epoch_s=best, env_steps_per_s=iterations / best, sequential_epoch_s=sequential,
               speedup_over_sequential=sequential / best)


def part_collect(env: str, iterations: int) -> dict:
    """The paper protocol's collection alone (all iterations in warm-up: act, step, store; no update)."""
    cfg = build_config(dict(preset="paper", env=env, algo="apaa", num_seeds=10, num_envs=1, batch_size=256,
                            buffer_size=1_000_000, warmup_steps=10**9, eval_every=iterations))
    return dict(part="collect", env=env, xla_flags=os.environ.get("XLA_FLAGS", ""), **time_epochs(cfg, require_learning=False))


FAST_SET: list[str] = []  # --set: key=value overrides of every fast-settings config, children's too


def fast_config(env: str, iterations: int, warmup: int = 8192):
    base = dict(env=env, algo="apaa", num_seeds=1, num_envs=128, updates_per_step=32, batch_size=512,
                buffer_size=1_000_000, warmup_steps=warmup, eval_every=128 * iterations)
    return build_config([f"{key}={value}" for key, value in base.items()] + FAST_SET)


def part_fast(env: str, iterations: int, algo: str = "apaa") -> dict:
    cfg = dataclasses.replace(fast_config(env, iterations, warmup=128), algo=algo)
    return dict(part="fast", env=env, algo=algo, xla_flags=os.environ.get("XLA_FLAGS", ""), set=FAST_SET,
                **time_epochs(cfg))


def part_overlap(env: str, fast_iterations: int, paper_iterations: int, names=("fast", "paper"),
                 stream: bool = False):
    """APAA's fast loop, then the paper protocol, each with selects (the baseline: overlap needs no
    cond in the step), with the env step and the updates made independent, and (``stream``) with
    the env step also on a second GPU stream; one row as each ends. 256 warm-up steps in both
    settings, so the overlapped updates never draw from an empty buffer. The stream loop is opt-in:
    with jax 0.11.2 on a GPU XLA aborts the process compiling it (BENCHMARKS.md)."""
    flags = os.environ.get("XLA_FLAGS", "")
    settings = _loop_settings(env, fast_iterations, paper_iterations, names, fast_warmup=256)
    loops = {"selects": select_instead_of_conds, "overlap": lambda t: overlap_collection(t, on_stream=False)}
    if stream:
        loops["overlap_stream"] = overlap_collection
    for setting, cfg in settings.items():
        for loop, make in loops.items():
            yield dict(part="overlap", env=env, algo=cfg.algo, setting=setting, loop=loop, xla_flags=flags,
                       **time_epochs(cfg, loop=make(build_trainer(cfg))))


def _loop_settings(env: str, fast_iterations: int, paper_iterations: int, names, fast_warmup: int) -> dict:
    """The ``conds`` and ``overlap`` parts' configs by name: APAA's fast loop and the paper protocol
    (10 seeds × 1 env, 200k buffers)."""
    make = {"fast": lambda: dataclasses.replace(fast_config(env, fast_iterations, warmup=fast_warmup), algo="apaa"),
            "paper": lambda: paper_config(env, paper_iterations, buffer_size=200_000)}
    unknown = [n for n in names if n not in make]
    if unknown:
        raise SystemExit(f"--settings: unknown setting {unknown[0]!r}; allowed: fast, paper")
    return {name: make[name]() for name in names}


def part_conds(env: str, fast_iterations: int, paper_iterations: int, names=("fast", "paper")):
    """APAA's fast loop, then the paper protocol, each with its conds and with selects; one row as each ends."""
    flags = os.environ.get("XLA_FLAGS", "")
    settings = _loop_settings(env, fast_iterations, paper_iterations, names, fast_warmup=128)
    for setting, cfg in settings.items():
        for loop in ("conds", "selects"):
            program = build_trainer(cfg) if loop == "conds" else select_instead_of_conds(build_trainer(cfg))
            yield dict(part="conds", env=env, algo=cfg.algo, setting=setting, loop=loop, xla_flags=flags,
                       **time_epochs(cfg, loop=program))


def _per_call_s(fn, *args, repeats: int = 3) -> float:
    """Best seconds of ``fn(*args)`` after one compiling call."""
    jax.block_until_ready(fn(*args))
    best = float("inf")
    for _ in range(repeats):
        t0 = time.perf_counter()
        jax.block_until_ready(fn(*args))
        best = min(best, time.perf_counter() - t0)
    return best


def part_profile(env: str, iterations: int, algo: str = "apaa", hlo_dir: str = "") -> dict:
    """Milliseconds per vectorised step of the fast loop, split into collection, sampling and updates;
    with ``hlo_dir`` the compiled update's HLO is written there (``update_<algo>.hlo.txt``)."""
    cfg = dataclasses.replace(fast_config(env, iterations, warmup=128), algo=algo)
    trainer = build_trainer(cfg)
    state, summary, _, step_s = _timed(trainer.run_epoch, trainer.init(), 2)  # leaves a filled buffer
    assert int(summary["learning_iterations"]) == iterations, "timed epochs must all learn"
    collect = time_epochs(dataclasses.replace(cfg, warmup_steps=10**9), require_learning=False)

    learn_step = learn_fn(cfg, trainer.agent)

    @jax.jit
    def learn(agent, buffer, key):
        def body(agent, k):
            agent, metrics = learn_step(agent, buffer, k)
            return agent, metrics["critic_loss"]
        return jax.lax.scan(body, agent, jax.vmap(lambda k: jax.random.split(k, iterations), out_axes=1)(key))

    batch = draw_batch_fn(cfg)(state.agent, state.buffer, state.key)  # one fixed batch per seed
    update = jax.vmap(trainer.agent.update)
    n_updates = iterations * cfg.updates_per_step

    @jax.jit
    def updates(agent, key):
        def body(agent, k):
            agent, metrics = update(agent, batch, k)
            return agent, metrics["critic_loss"]
        return jax.lax.scan(body, agent, jax.vmap(lambda k: jax.random.split(k, n_updates), out_axes=1)(key))

    learn_s = _per_call_s(learn, state.agent, state.buffer, state.key)
    updates_s = _per_call_s(updates, state.agent, state.key)
    eval_s = _per_call_s(trainer.evaluate, state.agent, trainer.eval_keys(0))
    one_update = jax.jit(update).lower(state.agent, batch, state.key).compile()
    if hlo_dir:
        with open(os.path.join(hlo_dir, f"update_{algo}.hlo.txt"), "w") as fh:
            fh.write(one_update.as_text())
    ms = 1e3 / iterations
    return dict(part="profile", env=env, algo=algo, set=FAST_SET, num_envs=cfg.num_envs, updates_per_step=cfg.updates_per_step,
                batch_size=cfg.batch_size,
                step_ms=step_s * ms, collect_ms=collect["epoch_s"] * ms, learn_ms=learn_s * ms,
                updates_ms=updates_s * ms, sampling_ms=(learn_s - updates_s) * ms,
                update_us=updates_s / n_updates * 1e6, kernels_per_update=kernel_count(one_update.as_text()),
                eval_s=eval_s, eval_episodes=cfg.eval_episodes, env_steps_per_s=cfg.steps_per_epoch / step_s)


def part_regime(env: str, iterations: int, algo: str, seeds: int) -> dict:
    """One loop shape (the fast settings under ``--set``, e.g. ``--set preset=throughput num_envs=1024 ...``)
    at ``seeds`` seeds in one program: steady env steps/s per seed and in total while learning, the
    milliseconds of a vectorised step and of its collection alone (act, env step, store: the same
    program with learning never starting), the update's share of the step (1 − collection / step), and
    device memory in use."""
    cfg = dataclasses.replace(fast_config(env, iterations, warmup=128), algo=algo, num_seeds=seeds)
    learning = time_epochs(cfg)
    collect = time_epochs(dataclasses.replace(cfg, warmup_steps=10**9), require_learning=False)
    ms = 1e3 / cfg.iterations_per_epoch
    row = dict(part="regime", env=env, algo=algo, set=FAST_SET, num_seeds=seeds, num_envs=cfg.num_envs,
               updates_per_step=cfg.updates_per_step, batch_size=cfg.batch_size, **learning,
               step_ms=learning["epoch_s"] * ms, collect_ms=collect["epoch_s"] * ms,
               update_share=1.0 - collect["epoch_s"] / learning["epoch_s"], **_memory_gib())
    gc.collect()
    return row


def _memory_gib() -> dict:
    stats = jax.devices()[0].memory_stats() or {}
    return {k + "_gib": round(stats[k] / 2**30, 2) for k in ("bytes_in_use", "peak_bytes_in_use") if k in stats}


def part_seeds(env: str, iterations: int, seeds: int, devices: str = "") -> dict:
    """Paper protocol with ``seeds`` seeds: how the cost of a seed falls as seeds are added.

    The seeds are sharded over every visible device unless ``devices`` (e.g. "0") picks some.
    """
    cfg = build_config(dict(preset="none", env=env, algo="apaa", num_seeds=seeds, num_envs=1, updates_per_step=1, batch_size=256,
                            buffer_size=200_000, warmup_steps=256, eval_every=iterations, devices=devices))
    used = len(cfg.devices) or jax.device_count()
    row = dict(part="seeds", env=env, num_seeds=seeds, devices=used, **time_epochs(cfg), **_memory_gib())
    gc.collect()
    return row


class _ReadyTimer(threading.Thread):
    """A thread that blocks until ``tree``'s arrays are computed and notes ``time.time()`` then
    (``join()`` it, then read ``.time``). ``block_until_ready`` waits with the GIL released, so it
    notes the moment even while the main thread runs Python."""

    def __init__(self, tree):
        super().__init__(daemon=True)
        self.tree, self.time = tree, float("nan")
        self.start()

    def run(self):
        jax.block_until_ready(self.tree)
        self.time = time.time()


def startup_child(env: str, launched: float, ahead: bool) -> None:
    """Launch -> first update -> first evaluation: one epoch of exactly the warm-up iterations, the
    last of which learns, then one evaluation; then a second epoch, all learning (its seconds).

    Serially (init compiled and run, then the epoch compiled and run, then the evaluation), or
    with ``ahead`` as ``loop.train`` launches (``apaa_jax.training.compile_ahead``): init and the epoch
    compiled at once on worker threads, init run when its compile is done, the epoch once both
    are, and the evaluation traced and compiled while the device runs that epoch. The first
    update's time is when the device finishes that epoch (``_ReadyTimer``), not when the host,
    busy tracing the evaluation, next looks (``evaluation_traced_by_s``, from the epoch's call).
    """
    from apaa_jax.training.compile_ahead import CompileAhead
    from apaa_jax.runs.compile_cache import enable_persistent_cache

    enable_persistent_cache()
    phases = dict(imports_s=time.time() - launched)
    t = time.time()
    cfg = fast_config(env, iterations=8192 // 128)  # the 64th iteration reaches 8,192 and learns
    trainer = build_trainer(cfg)
    phases["build_env_s"] = time.time() - t
    with CompileAhead() as programs:
        if ahead:
            trainer.compile_ahead(programs, "init", "run_epoch")
        t = time.time()
        programs.wait("init")
        state = jax.block_until_ready(trainer.init())
        phases["init_s"] = time.time() - t
        t = time.time()
        if ahead:
            programs.wait()
        else:
            trainer.run_epoch.lower(state).compile()
        phases["compile_epoch_s"] = time.time() - t
        t = time.time()
        state, summary = trainer.run_epoch(state)
        # The epoch's end as the device reaches it: with ``ahead`` the host traces the evaluation
        # (seconds of Python) before it reads the epoch, so its own read would count that trace.
        done_at = _ReadyTimer(summary)
        if ahead:
            trainer.compile_ahead(programs, "evaluate")
        jax.block_until_ready(summary)
        done_at.join()
        phases["warmup_and_first_update_s"] = done_at.time - t
        phases["evaluation_traced_by_s"] = time.time() - t
        first_update = done_at.time - launched
        assert int(summary["learning_iterations"]) == 1
        t = time.time()
        programs.wait()
        jax.block_until_ready(trainer.evaluate(state.agent, trainer.eval_keys(0)))
        phases["first_evaluation_s"] = time.time() - t
    first_evaluation = time.time() - launched
    t = time.time()  # a learning epoch after it: do programs compiled side by side (and GEMMs autotuned so) run as fast?
    state, summary = trainer.run_epoch(state)
    jax.block_until_ready(summary)
    phases["second_epoch_s"] = time.time() - t
    print(json.dumps(dict(part="startup", env=env, compile_ahead=ahead, launch_to_first_update_s=first_update,
                          launch_to_first_evaluation_s=first_evaluation, **phases)))


def trace_child(env: str, compile_epoch: bool = False) -> None:
    """Host-side seconds of a launch that no compile cache removes: building the task and the
    trainer (which traces the state's shapes), then tracing and lowering init, an epoch and an
    evaluation to XLA's input, compiling nothing. Run in a fresh process (``part_trace``), since
    JAX keeps traces for the rest of a process. With ``compile_epoch`` (the ``compile`` part) the
    lowered epoch is also compiled, with no persistent cache: XLA's seconds for the launch's
    longest compile, and the size of its HLO text, outside ``total_s``."""
    phases, epoch = {}, {}
    t = time.time()
    cfg = fast_config(env, iterations=8192 // 128)
    trainer = build_trainer(cfg)
    phases["build_env_and_trainer_s"] = time.time() - t
    for name, lower in (("init", lambda: trainer.init.lower()),
                        ("epoch", lambda: trainer.run_epoch.lower(trainer.abstract_state)),
                        ("evaluate", lambda: trainer.evaluate.lower(trainer.abstract_state.agent,
                                                                    trainer.abstract_state.key))):
        t = time.time()
        lowered = lower()
        phases[f"lower_{name}_s"] = time.time() - t
        if name == "epoch" and compile_epoch:
            t = time.time()
            lowered.compile()
            epoch = dict(compile_epoch_s=time.time() - t, epoch_hlo_chars=len(lowered.as_text()))
    print(json.dumps(dict(part="compile" if compile_epoch else "trace", env=env, total_s=sum(phases.values()),
                          **phases, **epoch)))


def _child_row(args: list[str], child_env: dict | None = None) -> dict:
    """This script run in a fresh process with ``args``; the JSON row it prints last. A child that
    fails raises with the end of its stderr (an XLA flag this jax rejects, say), not just its status."""
    out = subprocess.run([sys.executable, __file__, *args], capture_output=True, text=True, env=child_env)
    if out.returncode:
        raise RuntimeError(f"bench_train.py {' '.join(args)} exited with status {out.returncode}; "
                           f"its stderr ends:\n{out.stderr[-3000:]}")
    return json.loads(out.stdout.strip().splitlines()[-1])


def _fast_child_row(args: list[str], cache_dir: str) -> dict:
    """This script in a fresh process with ``args`` and the fast settings' ``--set``, its persistent
    compile cache in ``cache_dir`` (``off``: none); the row it prints, with the overrides."""
    child_env = {**os.environ, "APAA_JAX_CACHE_DIR": cache_dir}
    child_env.pop("JAX_COMPILATION_CACHE_DIR", None)
    return dict(_child_row([*args, "--set", *FAST_SET], child_env), set=FAST_SET)


def part_trace(env: str, compile_epoch: bool = False) -> dict:
    """``trace_child`` in a fresh process with no persistent compile cache; its row."""
    return _fast_child_row(["--trace-child", "--env", env] + ["--trace-compile"] * compile_epoch, "off")


def part_startup(env: str, cache_dir: str, cache: str, ahead: bool) -> dict:
    """One launch in a fresh process; ``cache`` labels the state of ``cache_dir`` (empty or filled)."""
    row = _fast_child_row(["--startup-child", str(time.time()), "--env", env] + ["--startup-ahead"] * ahead, cache_dir)
    return dict(row, compile_cache=cache, xla_flags=os.environ.get("XLA_FLAGS", ""))


def main():
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--env", default="humanoid")
    parser.add_argument("--parts", nargs="+", default=["startup", "paper", "collect", "fast"])
    parser.add_argument("--paper-iterations", type=int, default=2000)
    parser.add_argument("--fast-iterations", type=int, default=100)
    parser.add_argument("--fast-algos", nargs="+", default=["apaa", "sac"])
    parser.add_argument("--settings", nargs="+", default=["fast", "paper"],
                        help="conds, overlap: which loops (fast, paper)")
    parser.add_argument("--overlap-stream", action="store_true",
                        help="overlap: also the env step on a second GPU stream (aborts XLA in jax 0.11.2)")
    parser.add_argument("--cohort-algos", nargs="+", default=["apaa", "sac"])
    parser.add_argument("--seed-counts", type=int, nargs="+", default=[1, 10, 30, 60])
    parser.add_argument("--seeds-iterations", type=int, default=1000)
    parser.add_argument("--devices", default="", help="device ids for the seeds part (default: all visible)")
    parser.add_argument("--startup-child", type=float, default=0.0, help=argparse.SUPPRESS)
    parser.add_argument("--startup-modes", nargs="+", choices=["serial", "ahead"], default=["serial", "ahead"],
                        help="startup: launches with an empty cache in this order (serial: init, then the epoch; "
                             "ahead: as the CLI, all compiled at once), then each mode once more with its cache filled")
    parser.add_argument("--startup-ahead", action="store_true", help=argparse.SUPPRESS)
    parser.add_argument("--trace-child", action="store_true", help=argparse.SUPPRESS)
    parser.add_argument("--trace-compile", action="store_true", help=argparse.SUPPRESS)
    parser.add_argument("--hlo-dir", default="", help="profile: write each compiled update's HLO text here")
    parser.add_argument("--set", nargs="*", default=[], metavar="KEY=VALUE",
                        help="overrides of the fast settings (fast, profile, trace, compile, startup parts), "
                             "e.g. start_pool=8")
    parser.add_argument("--out", default="", help=OUT_HELP)
    args = parser.parse_args()
    FAST_SET[:] = args.set
    if args.startup_child:
        startup_child(args.env, args.startup_child, args.startup_ahead)
        return
    if args.trace_child:
        trace_child(args.env, args.trace_compile)
        return
    rows = []
    if "startup" in args.parts:  # first, before this process takes the GPU
        cache_dirs = {}  # each mode's last cache, filled by its empty-cache launch
        for mode in args.startup_modes:
            cache_dirs[mode] = tempfile.mkdtemp(prefix="apaa-xla-cache-")
            rows.append(part_startup(args.env, cache_dirs[mode], "empty", mode == "ahead"))
            print(json.dumps(rows[-1]), flush=True)
        for mode, cache_dir in cache_dirs.items():
            rows.append(part_startup(args.env, cache_dir, "filled", mode == "ahead"))
            print(json.dumps(rows[-1]), flush=True)
    if "compile" in args.parts:  # also in a child before this process takes the GPU
        rows.append(part_trace(args.env, compile_epoch=True))
        print(json.dumps(rows[-1]), flush=True)
    print(f"device: {jax.devices()[0].device_kind}  jax {jax.__version__}", flush=True)
    out = out_path(args.out, "bench_train")  # this process holds the GPU now: its card names the default

    def save():  # after every row, so a call cut off at its limit keeps what it measured
        with open(out, "w") as fh:
            json.dump(dict(device=jax.devices()[0].device_kind, jax=jax.__version__, **provenance(), rows=rows), fh,
                      indent=1)

    if rows:  # the startup and compile parts'
        save()
    jobs = {"paper": lambda: [part_paper(args.env, args.paper_iterations)],
            "collect": lambda: [part_collect(args.env, args.paper_iterations)],
            "fast": lambda: (part_fast(args.env, args.fast_iterations, a) for a in args.fast_algos),
            "profile": lambda: (part_profile(args.env, args.fast_iterations, a, args.hlo_dir) for a in args.fast_algos),
            "conds": lambda: part_conds(args.env, args.fast_iterations, args.paper_iterations, args.settings),
            "overlap": lambda: part_overlap(args.env, args.fast_iterations, args.paper_iterations, args.settings,
                                            args.overlap_stream),
            "cohort": lambda: part_cohort(args.env, args.paper_iterations, args.cohort_algos),
            "trace": lambda: [part_trace(args.env)],
            "seeds": lambda: (part_seeds(args.env, args.seeds_iterations, n, args.devices) for n in args.seed_counts),
            "regime": lambda: (part_regime(args.env, args.fast_iterations, a, n) for a in args.fast_algos
                               for n in args.seed_counts)}
    for part in [p for p in args.parts if p not in ("startup", "compile")]:
        if part not in jobs:
            raise SystemExit(f"--parts: unknown part {part!r}; allowed: startup, compile, {', '.join(jobs)}")
        for row in jobs[part]():
            rows.append(row)
            print(json.dumps(row), flush=True)
            save()


if __name__ == "__main__":
    main()
