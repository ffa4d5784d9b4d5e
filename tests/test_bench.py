"""benchmarks/bench_train.py's loops and counts (apaa_jax.studies.loop_variants): ``kernel_count`` (what
BENCHMARKS' "device operations per update" counts) and ``select_instead_of_conds`` (the ``conds`` part's loop
must compute what the loop itself does) and ``overlap_collection`` (the ``overlap`` part's); its ``trace``
and ``compile`` parts, run as the command, and the JSON it writes by default (where, and the commit in it)."""

import json
import re
import subprocess
import sys
from pathlib import Path

import jax
import jax.numpy as jnp
import pytest

from apaa_jax.analysis import layout, results
from apaa_jax.studies import loop_variants

SCRIPT = Path(__file__).resolve().parents[1] / "benchmarks" / "bench_train.py"

HLO = """HloModule jit_f, entry_computation_layout={(f32[4,4]{1,0}, f32[4,4]{1,0})->(f32[], f32[4,4]{1,0})}

%fused_computation (param_0: f32[4,4]) -> f32[4,4] {
  %param_0 = f32[4,4]{1,0} parameter(0)
  %constant_1 = f32[] constant(2)
  ROOT %multiply.1 = f32[4,4]{1,0} multiply(%param_0, %param_0)
}

ENTRY %main.2 (x.1: f32[4,4], y.1: f32[4,4]) -> (f32[], f32[4,4]) {
  %x.1 = f32[4,4]{1,0} parameter(0), metadata={op_name="x"}
  %y.1 = f32[4,4]{1,0} parameter(1), metadata={op_name="y"}
  %broadcast_multiply_fusion = f32[4,4]{1,0} fusion(%x.1), kind=kLoop, calls=%fused_computation
  %custom-call.3 = (f32[4,4]{1,0}, s8[0]{0}) custom-call(%x.1, %y.1), custom_call_target="__cublas$gemm"
  %get-tuple-element.4 = f32[4,4]{1,0} get-tuple-element(%custom-call.3), index=0
  %tanh_reduce_fusion = f32[] fusion(%get-tuple-element.4), kind=kLoop, calls=%fused_computation
  ROOT %tuple.1 = (f32[], f32[4,4]{1,0}) tuple(%tanh_reduce_fusion, %broadcast_multiply_fusion)
}
"""


def test_counts_the_entry_computations_fusions_and_library_calls_only():
    # two fusions and one cuBLAS call; parameters, the tuple element and the tuple are plumbing,
    # and the fused computation's own instructions run inside its fusion
    assert loop_variants.kernel_count(HLO) == 3


def test_a_program_with_more_work_compiles_to_more_operations():
    x = jnp.ones((8, 8))

    def count(fn):
        return loop_variants.kernel_count(jax.jit(fn).lower(x).compile().as_text())

    assert count(lambda x: x) <= 1  # at most the copy of the input that a non-donated output needs
    one = count(lambda x: jnp.tanh(x @ x).sum())
    assert one >= 1
    assert count(lambda x: (jnp.tanh(x @ x).sum(), jnp.exp(x.T @ (x + 1)).max())) > one


def test_the_loop_with_selects_for_its_conds_gives_the_conds_results():
    # what the ``conds`` part times must be the same computation: reset and learn both ways and
    # select, against the loop's conds; 8-step episodes reset within the epoch, warm-up ends in it
    from apaa_jax.config import build_config
    from apaa_jax.training.trainer import build_trainer

    cfg = build_config(dict(preset="none", env="pendulum", algo="apaa", num_seeds=2, num_envs=3, episode_length=8,
                            warmup_steps=12, eval_every=36, updates_per_step=2, batch_size=8, buffer_size=64,
                            total_steps=36))
    results = []
    for trainer, conds in ((build_trainer(cfg), 2), (loop_variants.select_instead_of_conds(build_trainer(cfg)), 0)):
        state = trainer.init()
        assert trainer.run_epoch.lower(state).compile().as_text().count(" conditional(") == conds
        results.append(trainer.run_epoch(state))
    (state_c, summary_c), (state_s, summary_s) = results
    assert int(summary_c["learning_iterations"]) == 9 == int(summary_s["learning_iterations"])  # from env step 12
    assert int(summary_c["train_episodes"].sum()) == 2 * 3 * (12 // 8)  # each env ended one episode
    for a, b in zip(jax.tree.leaves(state_c), jax.tree.leaves(state_s)):
        assert jnp.allclose(a, b, rtol=1e-5, atol=1e-6), (a, b)
    assert jnp.allclose(summary_c["critic_loss"], summary_s["critic_loss"], rtol=1e-5)


def test_the_overlapped_loop_learns_from_the_steps_before_and_stores_every_transition():
    # what the ``overlap`` part times: each step's updates draw from the buffer as it was before
    # that step's transitions, which end up stored all the same; the reference does exactly that
    # one step at a time (learn without storing, then store), with the selects loop's selects
    from apaa_jax.config import build_config
    from apaa_jax.training.trainer import act_fn, build_trainer, store

    cfg = build_config(dict(preset="none", env="pendulum", algo="apaa", num_seeds=2, num_envs=3, episode_length=8,
                            warmup_steps=12, eval_every=36, updates_per_step=2, batch_size=8, buffer_size=64,
                            total_steps=36))
    reference = build_trainer(cfg)
    act, advance = act_fn(cfg, reference.env, reference.agent), loop_variants.advance_by_select(cfg, reference.agent)

    @jax.jit
    def learn_then_store(state):
        agent, action, keys = act(state)
        env_state, transition, info = loop_variants.step_resetting_by_select(reference.env, state.env, action)
        state, out = advance(state, agent, env_state, info, keys)
        return store(state, transition), out["metrics"]["critic_loss"]

    expected, losses = reference.init(), []
    for _ in range(2 * cfg.iterations_per_epoch):  # two epochs: the flush at an epoch's end and the skip at its start
        expected, loss = learn_then_store(expected)
        losses.append(loss)

    overlapped = loop_variants.overlap_collection(build_trainer(cfg))
    state = overlapped.init()
    compiled = overlapped.run_epoch.lower(state).compile().as_text()
    assert " conditional(" not in compiled and '_xla_stream_annotation="1"' in compiled
    assert not re.search(r"= f32\[2,64,3\]\{[0-9,]*\} copy\(", compiled)  # the buffer's obs written in place
    for _ in range(2):
        state, summary = overlapped.run_epoch(state)
    assert int(summary["learning_iterations"]) == cfg.iterations_per_epoch
    assert int(state.buffer.size[0]) == 64 and int(state.buffer.insert_index[0]) == 2 * 36 % 64  # wrapped around
    for a, b in zip(jax.tree.leaves(expected), jax.tree.leaves(state)):
        assert jnp.allclose(a, b, rtol=1e-5, atol=1e-6), (a, b)
    late = jnp.mean(jnp.stack(losses[cfg.iterations_per_epoch:]), axis=0)
    assert jnp.allclose(summary["critic_loss"], late, rtol=1e-5)


def bench_rows(cwd: Path, *args: str) -> list[dict]:
    """The rows ``benchmarks/bench_train.py ARGS`` prints, one JSON object a line, run in ``cwd`` (where its
    JSON goes, under results/)."""
    proc = subprocess.run([sys.executable, str(SCRIPT), *args], cwd=cwd, capture_output=True, text=True,
                          timeout=600)
    assert proc.returncode == 0, proc.stderr[-3000:]
    return [json.loads(line) for line in proc.stdout.splitlines() if line.startswith("{")]


def test_the_trace_part_times_each_host_side_phase_in_a_fresh_process(tmp_path):
    (row,) = bench_rows(tmp_path, "--env", "pendulum", "--parts", "trace")
    phases = {k: v for k, v in row.items() if k.endswith("_s") and k != "total_s"}
    assert set(phases) == {"build_env_and_trainer_s", "lower_init_s", "lower_epoch_s", "lower_evaluate_s"}
    assert all(v > 0 for v in phases.values())
    assert row["total_s"] == pytest.approx(sum(phases.values()))
    # Without --out its JSON is today's file of this card under the current directory's results/, with the commit.
    (written,) = (tmp_path / "results").rglob("*.json")
    bench = layout.bench_folder(tmp_path / layout.ROOT, card=layout.card_label(results.device_name()))
    assert written == bench / "bench_train.json"
    data = json.loads(written.read_text())
    assert data["rows"] == [row] and data["versions"]["jax"] == jax.__version__
    assert (data["git"] or {}).get("commit") == (results.code_git() or {}).get("commit")


def test_the_compile_part_also_compiles_the_epoch_outside_the_trace_total(tmp_path):
    (row,) = bench_rows(tmp_path, "--env", "pendulum", "--parts", "compile", "--out", str(tmp_path / "compile.json"))
    assert json.loads((tmp_path / "compile.json").read_text())["rows"] == [row]  # written though no later part ran
    assert row["part"] == "compile" and row["compile_epoch_s"] > 0 and row["epoch_hlo_chars"] > 1000
    traced = {k: v for k, v in row.items() if k.endswith("_s") and k not in ("total_s", "compile_epoch_s")}
    assert row["total_s"] == pytest.approx(sum(traced.values()))
