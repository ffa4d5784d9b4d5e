"""apaa_jax.analysis.stats on synthetic curves whose answers are known: worked by hand, closed forms, coverage."""

import math
import types

import numpy as np
import pytest

from apaa_jax.analysis import plots, stats


def student_t_sf_closed_form(t: float, df: int) -> float:
    """P(T > t) of Student's t in closed form for df = 1, 2, 4."""
    if df == 1:
        return 0.5 - math.atan(t) / math.pi
    if df == 2:
        return 0.5 - t / (2.0 * math.sqrt(2.0 + t * t))
    x = t / math.sqrt(1.0 + t * t / 4.0)
    return 0.5 - 3.0 / 8.0 * x * (1.0 - x * x / 12.0)


# --------------------------------------------------------------------------- per-seed scores


def test_final_return_is_the_mean_of_the_last_k_evaluations_at_most_a_tenth_of_the_curve():
    long = np.array([np.arange(40.0), 100.0 + np.arange(40.0)])  # 40 evaluations: a tenth is 4
    np.testing.assert_array_equal(stats.final_return(long, k=2), [38.5, 138.5])
    np.testing.assert_array_equal(stats.final_return(long, k=1), [39.0, 139.0])
    np.testing.assert_array_equal(stats.final_return(long, k=10), [37.5, 137.5])  # capped at the last 4
    short = np.array([[0.0, 1.0, 2.0, 3.0, 4.0], [10.0, 10.0, 10.0, 20.0, 30.0]])
    np.testing.assert_array_equal(stats.final_return(short, k=10), [4.0, 30.0])  # a tenth of 5 < 1: the last one
    assert [stats.final_window(n, 10) for n in (1, 9, 10, 25, 100, 2000)] == [1, 1, 1, 2, 10, 10]
    with pytest.raises(ValueError, match="k: must be at least 1"):
        stats.final_return(short, k=0)


def test_auc_of_constant_and_linear_curves_is_exact_on_uneven_steps():
    steps = np.array([500, 1000, 2500, 4000, 10_000])
    constant = np.full((3, 5), -123.25)
    np.testing.assert_array_equal(stats.normalised_auc(steps, constant), [-123.25] * 3)
    linear = 2.0 + 0.01 * steps  # the trapezoid rule is exact for a line: the mean is its mid value
    assert stats.normalised_auc(steps, linear[None])[0] == pytest.approx((linear[0] + linear[-1]) / 2, rel=1e-12)


def test_auc_worked_by_hand():
    # steps 0, 1, 3 and returns 0, 2, 2: area 1 + 4 = 5 over a span of 3.
    assert stats.normalised_auc([0, 1, 3], np.array([[0.0, 2.0, 2.0]]))[0] == pytest.approx(5.0 / 3.0)
    assert stats.normalised_auc([700], np.array([[42.0]]))[0] == 42.0  # one evaluation: its value


@pytest.mark.parametrize("steps, curves, message", [
    ([1, 1, 2], np.zeros((2, 3)), "strictly increasing"),
    ([3, 2, 1], np.zeros((2, 3)), "strictly increasing"),
    ([1, 2], np.zeros((2, 3)), "do not match"),
])
def test_auc_refuses_bad_steps(steps, curves, message):
    with pytest.raises(ValueError, match=message):
        stats.normalised_auc(steps, curves)


# --------------------------------------------------------------------------- bootstrap intervals


def test_constant_values_give_a_degenerate_interval():
    est = stats.bootstrap_ci(np.full(10, 7.5))
    assert (est.mean, est.low, est.high, est.n) == (7.5, 7.5, 7.5, 10)


def test_interval_contains_the_mean_and_is_reproducible():
    values = np.random.default_rng(0).normal(3.0, 1.0, 10)
    first = stats.bootstrap_ci(values, rng=stats.make_rng(4))
    assert first == stats.bootstrap_ci(values, rng=stats.make_rng(4))
    assert first != stats.bootstrap_ci(values, rng=stats.make_rng(5))
    assert first.mean == pytest.approx(values.mean()) and first.low < first.mean < first.high
    wider = stats.bootstrap_ci(values, level=0.99, rng=stats.make_rng(4))
    assert wider.low < first.low and wider.high > first.high


def test_columns_are_independent_intervals_with_missing_values_left_out():
    values = np.array([[1.0, 5.0, np.nan], [3.0, 5.0, np.nan], [np.nan, 5.0, np.nan]])
    est = stats.bootstrap_ci(values, n_boot=2000)
    np.testing.assert_array_equal(est.n, [2, 3, 0])
    assert est.mean[0] == 2.0 and 1.0 <= est.low[0] < 2.0 < est.high[0] <= 3.0
    assert (est.mean[1], est.low[1], est.high[1]) == (5.0, 5.0, 5.0)
    assert np.isnan([est.mean[2], est.low[2], est.high[2]]).all()
    # trailing axes come back in their shape
    assert stats.bootstrap_ci(np.zeros((4, 2, 3))).mean.shape == (2, 3)


def test_interval_covers_the_true_mean_about_as_often_as_its_level():
    true_mean, sigma, seeds, trials = 5.0, 2.0, 30, 2000
    samples = np.random.default_rng(1).normal(true_mean, sigma, (seeds, trials))  # a column per trial
    est = stats.bootstrap_ci(samples, n_boot=2000, rng=stats.make_rng(2))
    coverage = np.mean((est.low <= true_mean) & (true_mean <= est.high))
    # Percentile bootstrap with 30 seeds: about 93 % at a nominal 95 % (binomial sd 0.6 %).
    assert 0.91 <= coverage <= 0.965, coverage


def test_interval_width_matches_normal_theory_with_many_seeds():
    values = np.random.default_rng(3).normal(0.0, 1.0, 400)
    est = stats.bootstrap_ci(values, rng=stats.make_rng(0))
    half_width = 1.959964 * values.std(ddof=1) / math.sqrt(values.size)
    assert (est.high - est.low) / 2 == pytest.approx(half_width, rel=0.05)


# --------------------------------------------------------------------------- comparing two algorithms


def test_well_separated_groups_differ_significantly():
    rng = np.random.default_rng(4)
    a, b = rng.normal(1000.0, 50.0, 10), rng.normal(500.0, 50.0, 10)
    cmp = stats.compare_means(a, b)
    assert cmp.diff == pytest.approx(a.mean() - b.mean())
    assert cmp.significant and 0 < cmp.low < cmp.diff < cmp.high
    assert cmp.p_welch < 1e-8
    reverse = stats.compare_means(b, a)
    assert reverse.diff == -cmp.diff and reverse.significant and reverse.high < 0


def test_identical_groups_do_not_differ():
    a = np.random.default_rng(5).normal(0.0, 1.0, 10)
    cmp = stats.compare_means(a, a.copy())
    assert cmp.diff == 0.0 and cmp.low < 0.0 < cmp.high and not cmp.significant
    assert cmp.p_welch == pytest.approx(1.0)


def test_constant_groups_give_a_degenerate_difference():
    cmp = stats.compare_means(np.full(5, 3.0), np.full(7, 1.0))
    assert (cmp.diff, cmp.low, cmp.high, cmp.significant) == (2.0, 2.0, 2.0, True)
    assert math.isnan(cmp.p_welch)  # no spread: the t-test is undefined


def test_false_positive_rate_of_same_distribution_groups_is_small():
    rng = np.random.default_rng(6)
    hits = [stats.compare_means(rng.normal(0, 1, 20), rng.normal(0, 1, 20), n_boot=2000,
                                rng=stats.make_rng(i)).significant for i in range(300)]
    assert 0.01 <= np.mean(hits) <= 0.12, np.mean(hits)  # nominal 5 %, the percentile bootstrap runs a bit over


# --------------------------------------------------------------------------- Welch's t-test


@pytest.mark.parametrize("df", [1, 2, 4])
@pytest.mark.parametrize("t", [0.0, 0.3, 1.0, 2.5, 12.0])
def test_student_t_tail_matches_its_closed_form(t, df):
    assert stats.student_t_sf(t, df) == pytest.approx(student_t_sf_closed_form(t, df), rel=1e-10, abs=1e-14)


def test_welch_worked_by_hand():
    # means 2 and 5, both variances 1 over 3 seeds: t = -3 / sqrt(2/3), Welch-Satterthwaite df = 4.
    t = 3.0 / math.sqrt(2.0 / 3.0)
    expected = 2.0 * student_t_sf_closed_form(t, 4)
    assert stats.welch_p_value([1.0, 2.0, 3.0], [4.0, 5.0, 6.0]) == pytest.approx(expected, rel=1e-10)


def test_welch_matches_scipy_where_available():
    scipy_stats = pytest.importorskip("scipy.stats")
    rng = np.random.default_rng(7)
    for na, nb, shift in [(10, 10, 0.5), (5, 12, 2.0), (3, 30, -1.0)]:
        a, b = rng.normal(0, 1, na), rng.normal(shift, 3, nb)
        want = scipy_stats.ttest_ind(a, b, equal_var=False).pvalue
        assert stats.welch_p_value(a, b) == pytest.approx(want, rel=1e-9)


def test_welch_is_undefined_without_two_seeds_or_spread():
    assert math.isnan(stats.welch_p_value([1.0], [2.0, 3.0]))
    assert math.isnan(stats.welch_p_value([1.0, 1.0], [2.0, 2.0]))


# --------------------------------------------------------------------------- the table


def cell(env, algo, value, seeds=4, evals=5):
    """A cell whose every seed scores the constant ``value`` (so every statistic is known)."""
    return types.SimpleNamespace(env=env, algo=algo, env_steps=np.arange(1, evals + 1) * 100,
                                 eval_return=np.full((seeds, evals), float(value)))


def test_summary_table_of_constant_curves():
    rows = stats.summary_table([cell("hopper", "apaa", 10), cell("hopper", "sac", 4), cell("ant", "sac", 1)])
    apaa, sac, lone = rows
    assert (apaa["env"], apaa["algo"], apaa["seeds"], apaa["env_steps"], apaa["evaluations"]) == (
        "hopper", "apaa", 4, 500, 5)
    for metric in ("final", "auc"):
        assert (apaa[metric], apaa[f"{metric}_low"], apaa[f"{metric}_high"]) == (10.0, 10.0, 10.0)
        assert apaa[f"{metric}_diff"] is None and apaa["reference"] is None
        assert (sac[f"{metric}_diff"], sac[f"{metric}_diff_low"], sac[f"{metric}_diff_high"]) == (6.0, 6.0, 6.0)
        assert sac[f"{metric}_significant"] is True and sac["reference"] == "apaa"
        assert lone[f"{metric}_diff"] is None  # no APAA run on ant: nothing to compare with


def test_summary_table_rows_do_not_depend_on_the_other_cells():
    rng = np.random.default_rng(8)
    noisy = [types.SimpleNamespace(env="hopper", algo=a, env_steps=np.array([100, 200, 300]),
                                   eval_return=rng.normal(0, 1, (6, 3))) for a in ("apaa", "td3", "sac")]
    full = stats.summary_table(noisy)
    assert stats.summary_table([noisy[0], noisy[2]])[1] == full[2]


def test_interval_quantiles_are_numpys_percentiles_with_nans_left_out():
    rng = np.random.default_rng(9)
    samples = rng.normal(size=(301, 40))
    samples[rng.random(samples.shape) < 0.3] = np.nan
    samples[:, 3] = np.nan  # a column with nothing present
    samples[1:, 4] = np.nan  # a column with one value
    low, high = stats._quantiles(samples, 0.9)
    with np.errstate(all="ignore"), pytest.warns(RuntimeWarning):
        want = np.nanpercentile(samples, [5.0, 95.0], axis=0)
    np.testing.assert_allclose(low, want[0], rtol=1e-12)
    np.testing.assert_allclose(high, want[1], rtol=1e-12)
    assert np.isnan(low[3]) and low[4] == high[4] == samples[0, 4]
    complete = rng.normal(size=(301, 5))  # no NaN: numpy's own quantiles
    np.testing.assert_allclose(stats._quantiles(complete, 0.9), np.percentile(complete, [5.0, 95.0], axis=0))


def test_moving_average_is_the_trailing_mean_of_present_values():
    curves = np.array([[1.0, 2.0, 3.0, 4.0, 5.0], [np.nan, 2.0, np.nan, np.nan, np.nan]])
    np.testing.assert_array_equal(stats.moving_average(curves, 2), [[1.0, 1.5, 2.5, 3.5, 4.5],
                                                                    [np.nan, 2.0, 2.0, np.nan, np.nan]])
    np.testing.assert_array_equal(stats.moving_average(curves, 1), curves)
    np.testing.assert_allclose(stats.moving_average(curves[:1], 3), [[1.0, 1.5, 2.0, 3.0, 4.0]])
    with pytest.raises(ValueError, match="window"):
        stats.moving_average(curves, 0)


def test_runs_of_unequal_budgets_are_compared_at_the_shorter_one():
    # APAA's run goes on to 500 steps and jumps to 100 after 300; SAC stopped at 300: the difference
    # must be the one at 300 (10 − 4 over the evaluations up to it), not APAA's later 100
    apaa = cell("hopper", "apaa", 10)
    apaa.eval_return[:, 3:] = 100.0
    rows = stats.summary_table([apaa, cell("hopper", "sac", 4, evals=3)])
    ref, sac = rows
    assert ref["final"] == 100.0 and ref["compared_at"] is None  # its own row: its whole run
    assert (sac["env_steps"], sac["compared_at"]) == (300, 300)
    for metric in ("final", "auc"):
        assert (sac[f"{metric}_diff"], sac[f"{metric}_diff_low"], sac[f"{metric}_diff_high"]) == (6.0, 6.0, 6.0)
    assert "(at 300)" in plots.table_markdown(rows)


# --------------------------------------------------------------------------- robust aggregates (rliable)

# 10 seeds x 3 tasks of made-up scores, and the numbers rliable 1.2.0 gives for them: computed in a
# separate environment (rliable 1.2.0, arch 7.2.0, numpy 2.4, pandas 2.x, scipy 1.17) by
#   np.random.seed(0); library.get_interval_estimates({"x": scores[:, j:j + 1]},
#       lambda x: np.array([metrics.aggregate_iqm(x)]), reps=50000)              # one task
#   library.get_interval_estimates({"x": norm}, ..., reps=50000)                  # the three pooled
#   library.create_performance_profile({"x": norm}, [0, 0.25, 0.5, 0.75], reps=20000)
# with norm = each task min-max normalised over its 10 runs. Their bootstrap draws are not ours, so the
# intervals agree to Monte Carlo error (and the IQM of 10 values moves in steps of 1/6 of a score gap).
RLIABLE_SCORES = np.array([
    [1.0, 10.0, -3.0], [4.0, 12.0, -1.0], [2.0, 30.0, 0.5], [9.0, 11.0, 2.0], [3.0, 14.0, -2.5],
    [7.0, 13.0, 1.0], [5.0, 9.0, 0.0], [6.0, 15.0, 4.0], [8.0, 12.5, -0.5], [0.0, 16.0, 3.0]])
RLIABLE_TASKS = [(4.5, 2.1666666666666665, 6.833333333333333), (12.916666666666666, 11.083333333333334, 16.833333333333332),
                 (0.3333333333333333, -1.25, 1.9166666666666667)]
RLIABLE_POOLED = (0.35763889, 0.24107142857142855, 0.5074404761904762)
RLIABLE_PROFILE = ([0.9, 0.6, 0.3333333333333333, 0.2], [0.7666666666666667, 0.43333333333333335, 0.16666666666666666,
                   0.06666666666666667], [1.0, 0.7666666666666667, 0.5, 0.3333333333333333])


def test_iqm_worked_by_hand():
    assert stats.iqm(np.arange(10.0)[::-1]) == pytest.approx(4.5)  # drops 0, 1 and 8, 9: the mean of 2..7
    assert stats.iqm([1.0, 2.0, 100.0]) == pytest.approx(103.0 / 3)  # under 4 values: the plain mean
    assert stats.iqm([0.0, 1.0, 2.0, 1000.0]) == pytest.approx(1.5)  # ⌊4/4⌋ = 1 off each end
    np.testing.assert_allclose(stats.iqm(RLIABLE_SCORES, axis=0), [t[0] for t in RLIABLE_TASKS])
    scipy_stats = pytest.importorskip("scipy.stats")
    x = np.random.default_rng(0).normal(size=(7, 13))
    np.testing.assert_allclose(stats.iqm(x, axis=1), scipy_stats.trim_mean(x, 0.25, axis=1))


def test_iqm_intervals_match_rliable():
    for j, (point, low, high) in enumerate(RLIABLE_TASKS):
        est = stats.iqm_ci(RLIABLE_SCORES[:, j], n_boot=50_000)
        gap = np.ptp(RLIABLE_SCORES[:, j]) / 6  # one step of the IQM of 10 values, at most
        assert est.mean == pytest.approx(point) and est.n == 10
        assert est.low == pytest.approx(low, abs=gap) and est.high == pytest.approx(high, abs=gap)
    norm = (RLIABLE_SCORES - RLIABLE_SCORES.min(0)) / np.ptp(RLIABLE_SCORES, axis=0)
    pooled = stats.iqm_ci(*norm.T, n_boot=50_000)
    assert pooled.mean == pytest.approx(RLIABLE_POOLED[0]) and pooled.n == 30
    assert pooled.low == pytest.approx(RLIABLE_POOLED[1], abs=0.01)
    assert pooled.high == pytest.approx(RLIABLE_POOLED[2], abs=0.01)
    profile = stats.performance_profile(*norm.T, taus=[0.0, 0.25, 0.5, 0.75], n_boot=20_000)
    np.testing.assert_allclose(profile.mean, RLIABLE_PROFILE[0])
    np.testing.assert_allclose(profile.low, RLIABLE_PROFILE[1], atol=0.034)  # one run of 30 either way
    np.testing.assert_allclose(profile.high, RLIABLE_PROFILE[2], atol=0.034)


def test_stratified_bootstrap_resamples_within_each_task():
    # two tasks whose values never mix: a resample of task 0 holds only its own values, at its own size
    seen = []
    means = stats.stratified_bootstrap([[1.0, 2.0], [10.0, 20.0, 30.0]],
                                       lambda groups: seen.extend(groups) or np.mean(groups[1], axis=1), n_boot=200,
                                       rng=stats.make_rng(0))
    assert means.shape == (200,) and 10.0 <= means.min() < means.max() <= 30.0
    assert seen[0].shape == (200, 2) and seen[1].shape == (200, 3)
    assert set(np.unique(seen[0])) == {1.0, 2.0} and set(np.unique(seen[1])) == {10.0, 20.0, 30.0}
    assert stats.iqm_ci(np.full(10, 3.0)) == stats.Estimate(3.0, 3.0, 3.0, 10)
    with pytest.raises(ValueError, match="at least one finite value"):
        stats.iqm_ci([1.0, 2.0], [np.nan])


def test_profile_counts_runs_strictly_above_tau_each_task_weighted_equally():
    # task A: 2 runs (0, 1), task B: 4 runs (0, 0.5, 0.5, 1): at τ = 0.5, A has 1/2 above, B 1/4: mean 3/8
    profile = stats.performance_profile([0.0, 1.0], [0.0, 0.5, 0.5, 1.0], taus=[-0.1, 0.0, 0.5, 1.0], n_boot=100)
    np.testing.assert_allclose(profile.mean, [1.0, (1 / 2 + 3 / 4) / 2, (1 / 2 + 1 / 4) / 2, 0.0])
    assert np.all(profile.low <= profile.mean) and np.all(profile.mean <= profile.high)


def test_minmax_normalise_maps_the_worst_run_to_0_and_the_best_to_1():
    out = stats.minmax_normalise({"a": [2.0, 4.0], "b": [np.nan, 6.0, 3.0]})
    np.testing.assert_allclose(out["a"], [0.0, 0.5])
    np.testing.assert_allclose(out["b"], [np.nan, 1.0, 0.25])
    np.testing.assert_allclose(stats.minmax_normalise({"a": [5.0]}, low=0.0, high=10.0)["a"], [0.5])  # a fixed rule
    with pytest.raises(ValueError, match="need high > low"):
        stats.minmax_normalise({"a": [1.0, 1.0]})


def test_holm_worked_by_hand():
    # sorted: 0.01·4 = 0.04, 0.03·3 = 0.09, 0.04·2 = 0.08 → 0.09 (monotone), 0.2·1 = 0.2
    np.testing.assert_allclose(stats.holm([0.01, 0.04, 0.03, 0.2]), [0.04, 0.09, 0.09, 0.2])
    np.testing.assert_allclose(stats.holm([0.5, 0.4]), [0.8, 0.8])  # capped by the monotone step, not 1
    # m = 2: 0.7·2 capped at 1, and 0.9·1 raised to it (an adjusted p never falls below a smaller p's)
    np.testing.assert_allclose(stats.holm([0.9, 0.7, np.nan]), [1.0, 1.0, np.nan])
    assert stats.holm([]).shape == (0,)
    with pytest.raises(ValueError, match="p_values: must be in"):
        stats.holm([1.5])


def test_permutation_test_worked_by_hand():
    # 3 against 3, means (IQM of 3 values): 20 splits; |diff| = 3 only for {1,2,3}|{4,5,6} and its mirror
    assert stats.permutation_p_value([1.0, 2.0, 3.0], [4.0, 5.0, 6.0]) == pytest.approx(2 / 20)
    assert stats.permutation_p_value([1.0, 2.0], [1.0, 2.0]) == pytest.approx(1.0)  # every split is as far
    assert math.isnan(stats.permutation_p_value([np.nan], [1.0]))
    # more splits than max_exact: random ones, p = (1 + hits) / (1 + n_perm) > 0
    rng = np.random.default_rng(3)
    a, b = rng.normal(0, 1, 10), rng.normal(5, 1, 10)
    assert stats.permutation_p_value(a, b, max_exact=10, n_perm=999) == pytest.approx(1 / 1000)
    # 10 against 10 runs exactly (184,756 splits). The IQM keeps the middle 6 of each group, so a split
    # keeps the observed difference while each group's middle 6 stay: the low group must hold its own two
    # smallest, and its two largest may be any 2 of {its 2 largest, the other's 2 smallest}: C(4, 2) = 6,
    # and as many mirrored, 12 splits in all
    assert stats.permutation_p_value(np.arange(10.0), np.arange(10.0) + 100) == pytest.approx(12 / 184_756)


def test_compare_iqm_of_separated_and_identical_groups():
    rng = np.random.default_rng(4)
    a, b = rng.normal(1000.0, 50.0, 10), rng.normal(500.0, 50.0, 10)
    cmp = stats.compare_iqm(a, b)
    assert cmp.diff == pytest.approx(stats.iqm(a) - stats.iqm(b)) and 0 < cmp.low < cmp.diff < cmp.high
    assert cmp.p == pytest.approx(12 / 184_756)  # every a above every b: test_permutation_test_worked_by_hand
    same = stats.compare_iqm(a, a.copy())
    assert same.diff == 0.0 and same.low < 0 < same.high and same.p == pytest.approx(1.0)


def timed_cell(env, algo, returns, steps, wall):
    returns = np.asarray(returns, dtype=float)
    return types.SimpleNamespace(env=env, algo=algo, env_steps=np.asarray(steps), wall_s=np.asarray(wall, dtype=float),
                                 eval_return=returns)


def test_matched_budgets_cut_every_cell_of_an_env_at_its_shortest_run_by_steps_or_by_seconds():
    # APAA: 3 evaluations at 100, 200, 300 steps taking 10, 20, 30 s; SAC: 2 at 100, 200 steps taking 5, 40 s
    apaa = timed_cell("hopper", "apaa", [[1.0, 2.0, 3.0]] * 2, [100, 200, 300], [10, 20, 30])
    sac = timed_cell("hopper", "sac", [[5.0, 7.0]] * 2, [100, 200], [5, 40])
    assert stats.matched_budget([apaa, sac]) == {"hopper": 200.0}
    assert stats.matched_budget([apaa, sac], "wall_s") == {"hopper": 30.0}
    by_steps = stats.matched_scores([apaa, sac], k=1)
    np.testing.assert_allclose(by_steps[("hopper", "apaa")]["final"], [2.0, 2.0])  # at 200 steps
    np.testing.assert_allclose(by_steps[("hopper", "apaa")]["auc"], [1.5, 1.5])
    by_time = stats.matched_scores([apaa, sac], "wall_s", k=1)
    np.testing.assert_allclose(by_time[("hopper", "apaa")]["final"], [3.0, 3.0])  # at 30 s: all of APAA's
    np.testing.assert_allclose(by_time[("hopper", "sac")]["final"], [5.0, 5.0])  # at 30 s SAC has only its first
    assert by_time[("hopper", "sac")]["evaluations"] == 1
    # the AUC of a clock in seconds: steps 10, 20, 30 s and returns 1, 2, 3: the mean return 2
    np.testing.assert_allclose(by_time[("hopper", "apaa")]["auc"], [2.0, 2.0])
    no_wall = timed_cell("hopper", "td3", [[1.0, 1.0]], [100, 200], [np.nan, np.nan])
    assert ("hopper", "td3") not in stats.matched_scores([apaa, sac, no_wall], "wall_s")
    with pytest.raises(ValueError, match="clock: must be one of env_steps, wall_s"):
        stats.matched_budget([apaa], "epochs")
    # a budget given per env cuts there instead: APAA at 100 steps, its first evaluation alone
    at_100 = stats.matched_scores([apaa, sac], k=1, budgets={"hopper": 100.0})
    np.testing.assert_allclose(at_100[("hopper", "apaa")]["final"], [1.0, 1.0])
    assert at_100[("hopper", "sac")]["evaluations"] == 1


def test_compare_iqm_gaps_is_the_difference_of_two_iqm_differences_with_an_interval_around_it():
    # IQMs (the middle 2 of 4 values): a1 3.5, b1 1.5 (gap +2); a2 10.5, b2 4.5 (gap +6): the gaps differ by −4
    a1, b1, a2, b2 = [1, 3, 4, 9], [0, 1, 2, 5], [2, 10, 11, 40], [0, 4, 5, 7]
    est = stats.compare_iqm_gaps(a1, b1, a2, b2, n_boot=2_000, rng=stats.make_rng(0))
    assert est.mean == pytest.approx(-4.0) and est.n == 16
    assert est.low < -4.0 < est.high
    # equal gaps in the two settings differ by 0, and a constant shift of one setting does not move it
    same = stats.compare_iqm_gaps(a1, b1, np.add(a1, 100), np.add(b1, 100), n_boot=500)
    assert same.mean == pytest.approx(0.0)


def test_iqm_table_holm_adjusts_over_the_baselines_of_each_env():
    rng = np.random.default_rng(5)
    steps, wall = [100, 200, 300], [1.0, 2.0, 3.0]
    cells = [timed_cell("hopper", algo, rng.normal(level, 1.0, (10, 3)), steps, wall)
             for algo, level in (("apaa", 10.0), ("sac", 10.5), ("td3", 0.0), ("ddpg", 9.0))]
    cells.append(timed_cell("ant", "sac", rng.normal(0, 1, (10, 3)), steps, wall))
    rows = stats.iqm_table(cells, n_boot=500)
    assert [(r["env"], r["algo"]) for r in rows] == [("hopper", a) for a in ("apaa", "sac", "td3", "ddpg")] + [
        ("ant", "sac")]
    apaa, *baselines, lone = rows
    assert apaa["final_diff"] is None and apaa["final_p_holm"] is None and lone["reference"] is None
    for metric in ("final", "auc"):
        raw = [r[f"{metric}_p"] for r in baselines]
        np.testing.assert_allclose([r[f"{metric}_p_holm"] for r in baselines], stats.holm(raw))
        assert [r[f"{metric}_significant"] for r in baselines] == [p < 0.05 for p in stats.holm(raw)]
    td3 = baselines[1]
    assert td3["final_significant"] and td3["final_diff"] == pytest.approx(
        stats.iqm(stats.final_return(cells[0].eval_return)) - stats.iqm(stats.final_return(cells[2].eval_return)))


def test_iqm_table_of_one_metric_is_that_metrics_columns_of_the_full_table():
    rng = np.random.default_rng(6)
    cells = [timed_cell("hopper", algo, rng.normal(level, 1.0, (10, 3)), [100, 200, 300], [1.0, 2.0, 3.0])
             for algo, level in (("apaa", 10.0), ("sac", 9.0), ("td3", 0.0))]
    full, final = stats.iqm_table(cells, n_boot=300), stats.iqm_table(cells, n_boot=300, metrics=("final",))
    for f, one in zip(full, final):
        assert not any(key.startswith("auc") for key in one)
        assert one == {key: value for key, value in f.items() if not key.startswith("auc")}
    with pytest.raises(ValueError, match="metrics: each must be final or auc; got .'return'."):
        stats.iqm_table(cells, metrics=("return",))


def test_profile_scores_normalise_each_env_over_every_algorithm():
    steps, wall = [100, 200], [1.0, 2.0]
    cells = [timed_cell("hopper", "apaa", [[0.0, 10.0], [0.0, 20.0]], steps, wall),
             timed_cell("hopper", "sac", [[0.0, 30.0], [0.0, 0.0]], steps, wall),
             timed_cell("ant", "apaa", [[1.0, 1.0]], steps, wall), timed_cell("ant", "sac", [[1.0, 1.0]], steps, wall)]
    scores = stats.profile_scores(cells, k=1)
    assert list(scores) == ["apaa", "sac"] and len(scores["apaa"]) == 1  # ant: all runs alike, left out
    np.testing.assert_allclose(scores["apaa"][0], [1 / 3, 2 / 3])
    np.testing.assert_allclose(scores["sac"][0], [1.0, 0.0])


def test_protocol_table_cuts_every_protocol_at_the_last_env_step_they_share_and_compares_the_gaps():
    # paper: evaluations at 100 and 200 steps; throughput: at 200 and 400. Shared: 200.
    paper = [timed_cell("hopper", "apaa", [[1, 2], [1, 4], [1, 6], [1, 8]], [100, 200], [1, 2]),
             timed_cell("hopper", "sac_t", [[0, 10], [0, 12], [0, 14], [0, 16]], [100, 200], [1, 2])]
    fast = [timed_cell("hopper", "apaa", [[3, 9]] * 4, [200, 400], [1, 2]),
            timed_cell("hopper", "sac_t", [[1, 0]] * 4, [200, 400], [1, 2]),
            timed_cell("walker2d", "apaa", [[0]], [50], [1])]
    assert stats.common_env_step(paper + fast[:2]) == 200.0
    table = stats.protocol_table({"paper": paper, "throughput": fast}, "hopper", n_boot=500)
    assert table["budget"] == 200.0
    by_name = {r["protocol"]: r for r in table["rows"]}
    # IQM of 4 values: the middle 2. paper APAA at 200: 2, 4, 6, 8 → 5; SAC-t 10..16 → 13; throughput 3 and 1
    assert by_name["paper"]["apaa"]["iqm"] == pytest.approx(5.0) and by_name["paper"]["sac_t"]["iqm"] == pytest.approx(13.0)
    assert by_name["paper"]["diff"]["diff"] == pytest.approx(-8.0)
    assert by_name["throughput"]["diff"]["diff"] == pytest.approx(2.0)
    assert by_name["throughput"]["evaluations"] == 1 and by_name["paper"]["evaluations"] == 2
    (gap,) = table["gaps"]
    assert (gap["protocol"], gap["against"]) == ("throughput", "paper") and gap["diff"] == pytest.approx(10.0)
    with pytest.raises(ValueError, match="protocol 'throughput': no walker2d cell of sac_t"):
        stats.protocol_table({"throughput": fast, "paper": paper}, "walker2d", n_boot=10)
    with pytest.raises(ValueError, match="share no evaluation"):
        stats.common_env_step([paper[0], timed_cell("hopper", "td3", [[0]], [300], [1])])
