"""apaa_jax.training.cohort: runs of one task stepped as one env batch are the runs alone, and mismatches are refused."""

import dataclasses

import jax
import numpy as np
import pytest
from conftest import TINY

from apaa_jax.training.cohort import build_cohort
from apaa_jax.config import ConfigError, build_config
from apaa_jax.training.trainer import build_trainer

LOOP = dict(TINY, num_envs=2, total_steps=600, eval_every=300, warmup_steps=200)


def configs(**shared):
    return [build_config(dict(LOOP, algo="apaa", seed=0, num_seeds=2, **shared)),
            build_config(dict(LOOP, algo="sac", seed=7, num_seeds=3, updates_per_step=2, **shared))]


def alone(cfg, epochs):
    trainer = build_trainer(cfg)
    state, summaries = trainer.init(), []
    for _ in range(epochs):
        state, summary = trainer.run_epoch(state)
        summaries.append(jax.device_get(summary))
    return jax.device_get(state), summaries


@pytest.mark.parametrize("start_pool", [0, 3])
def test_each_member_of_a_cohort_ends_where_it_would_alone(start_pool):
    cfgs = configs(start_pool=start_pool)
    cohort = build_cohort(cfgs)
    states, together = cohort.init(), []
    for _ in range(2):
        states, summaries = cohort.run_epoch(states)
        together.append(jax.device_get(summaries))
    assert cohort.trace_counts == {"run_epoch": 1}
    for i, cfg in enumerate(cfgs):
        state, summaries = alone(cfg, 2)
        assert int(summaries[-1]["learning_iterations"]) > 0  # the compared epochs learned
        mine = jax.device_get(states[i])
        for path, a, b in zip(jax.tree_util.tree_leaves_with_path(state), jax.tree.leaves(state),
                              jax.tree.leaves(mine)):
            np.testing.assert_array_equal(a, b, err_msg=f"{cfg.algo}: {jax.tree_util.keystr(path[0])}")
        for epoch in range(2):
            for name, value in summaries[epoch].items():
                np.testing.assert_array_equal(value, together[epoch][i][name], err_msg=f"{cfg.algo} {name}")


@pytest.mark.parametrize("change, key", [({"num_envs": 4}, "num_envs"), ({"eval_every": 400}, "eval_every"),
                                         ({"env": "hopper"}, "env"), ({"total_steps": 900}, "total_steps"),
                                         ({"start_pool": 3}, "start_pool")])
def test_a_cohort_refuses_members_that_cannot_share_one_env_step(change, key):
    cfgs = configs()
    other = build_config(dict(LOOP, algo="sac", **change))
    with pytest.raises(ConfigError, match=f"^{key}: the runs of a cohort must share it"):
        build_cohort([cfgs[0], other])


# --------------------------------------------------------------------------- loop.train_cohort

TIMING = {"wall_s", "env_steps_per_s", "total_env_steps_per_s"}


def science(rows):
    return [{k: v for k, v in row.items() if k not in TIMING} for row in rows]


@pytest.fixture(scope="module")
def cohort_runs(tmp_path_factory):
    from apaa_jax.runs.loop import train_cohort

    root = tmp_path_factory.mktemp("cohort")
    dirs = [root / "apaa", root / "sac"]
    return dirs, train_cohort(configs(), run_dirs=dirs)


def test_train_cohort_writes_each_run_as_train_alone_would(cohort_runs, tmp_path):
    from apaa_jax.runs.loop import train
    from apaa_jax.runs.rundir import read_metrics

    dirs, results = cohort_runs
    assert all(r.finished for r in results) and [r.run_dir for r in results] == dirs
    for cfg, run_dir, result in zip(configs(), dirs, results):
        solo = train(cfg, run_dir=tmp_path / cfg.algo, progress=False)
        assert len(result.rows) == cfg.num_epochs == 2
        assert science(read_metrics(run_dir)) == science(read_metrics(solo.run_dir))  # as written: NaN is null
        assert [r["env_steps"] for r in result.rows] == [300, 600]
        assert (run_dir / "config.yaml").read_text() == (tmp_path / cfg.algo / "config.yaml").read_text().replace(
            str(tmp_path / cfg.algo), str(run_dir))


def test_train_cohort_stopped_by_its_time_limit_resumes_exactly(cohort_runs, tmp_path):
    from apaa_jax.runs.loop import train_cohort

    dirs, whole = cohort_runs
    cut = [tmp_path / "apaa", tmp_path / "sac"]
    first = train_cohort(configs(), run_dirs=cut, time_limit_s=1e-3)  # the first epoch always runs, then stop
    assert [len(r.rows) for r in first] == [1, 1] and not any(r.finished for r in first)
    resumed = train_cohort([dataclasses.replace(cfg, resume=str(d)) for cfg, d in zip(configs(), cut)])
    assert all(r.finished for r in resumed)
    from apaa_jax.runs.rundir import read_metrics

    for done, again, d_whole, d_cut in zip(whole, resumed, dirs, cut):
        assert science(read_metrics(d_cut)) == science(read_metrics(d_whole))
        for a, b in zip(jax.tree.leaves(jax.device_get(done.state)), jax.tree.leaves(jax.device_get(again.state))):
            np.testing.assert_array_equal(a, b)


def test_train_cohort_refuses_runs_at_different_epochs_before_writing(cohort_runs, tmp_path):
    from apaa_jax.runs.loop import train_cohort

    dirs, _ = cohort_runs
    before = sorted(p.name for p in dirs[0].iterdir())
    cfgs = configs()
    with pytest.raises(ConfigError, match=r"^resume: the runs of a cohort must continue from one epoch"):
        train_cohort([dataclasses.replace(cfgs[0], resume=str(dirs[0])), cfgs[1]], run_dirs=[None, tmp_path / "new"])
    assert not (tmp_path / "new").exists() and sorted(p.name for p in dirs[0].iterdir()) == before
