"""experiments/compare_variants.py over apaa_jax.studies.variants: its input checks (before anything is
compiled or written) and its table. Training a cohort is tests/test_cohort.py's; the comparison only builds
its configs and reports."""

import numpy as np
import pytest

from apaa_jax.analysis.results import CellResult
from apaa_jax.studies import variants
from apaa_jax.studies.spec import from_options
from experiments import compare_variants as script


def _args(tmp_path, *extra):
    return ["--env", "pendulum", "--name", "t", "--runs-root", str(tmp_path / "runs"),
            "--results-root", str(tmp_path / "res"), *extra]


@pytest.mark.parametrize("extra, says", [
    (["--variant", "a", "algo=apaa", "--variant", "a", "algo=sac"], "labels must differ"),
    (["--variant", "a/b", "algo=apaa"], "a label is a name"),
    (["--variant", "a", "algo=apaa", "--time-limit", "0"], "--time-limit: must be positive"),
])
def test_bad_arguments_exit_2_with_one_line(tmp_path, capsys, extra, says):
    with pytest.raises(SystemExit) as exit_:
        script.main(_args(tmp_path, *extra))
    assert exit_.value.code == 2
    err = capsys.readouterr().err.strip()
    assert says in err and "\n" not in err
    assert not (tmp_path / "runs").exists() and not (tmp_path / "res").exists()


@pytest.mark.parametrize("variant, says", [
    (["a", "algo=nope"], "variant a: algo"),
    (["b", "agent.beta=2"], "variant b: agent.beta"),
    (["c", "nokey=1"], "variant c: nokey"),
])
def test_a_bad_variant_is_named_and_nothing_is_written(tmp_path, capsys, variant, says):
    code = script.main(_args(tmp_path, "--variant", "ok", "algo=sac", "--variant", *variant))
    assert code == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith(f"error: {says}") and "\n" not in err
    assert not (tmp_path / "runs").exists() and not (tmp_path / "res").exists()


def test_each_variant_gets_preset_then_common_then_its_own_overrides(tmp_path):
    args = script.parse_args(_args(tmp_path, "--set", "batch_size=64", "agent.alpha=0.3",
                                   "--variant", "base", "algo=apaa",
                                   "--variant", "lr", "algo=sac", "agent.alpha=0.05", "agent.critic_lr=1e-3"))
    base, lr = variants.variant_configs(from_options(variants.VariantsSpec, args))
    assert (base.algo, lr.algo) == ("apaa", "sac")
    assert base.batch_size == lr.batch_size == 64
    assert (base.agent.alpha, lr.agent.alpha) == (0.3, 0.05)
    assert (base.agent.critic_lr, lr.agent.critic_lr) == (6e-4, 1e-3)  # the default preset's, then the variant's


def _cell(algo, steps, returns):
    returns = np.asarray(returns, dtype=float)
    return CellResult(env="pendulum", algo=algo, seeds=list(range(len(returns))), env_steps=np.asarray(steps),
                      eval_return=returns, value_bias=np.full_like(returns, np.nan),
                      wall_s=np.zeros(len(steps)), total_steps=steps[-1], config={})


def test_table_gives_each_variants_seed_mean_per_evaluation():
    text = variants.table({"a": _cell("apaa", [100, 200], [[1.0, 10.0], [3.0, 30.0]]),
                         "b-long": _cell("sac", [100, 200, 300], [[-5.0, 0.0, 7.0]])})
    lines = text.splitlines()
    assert lines[0].split() == ["env", "steps", "a", "b-long"]
    assert lines[1].split() == ["100", "2.0", "-5.0"]
    assert lines[2].split() == ["200", "20.0", "0.0"]
    assert lines[3].split() == ["300", "-", "7.0"]
