"""Statistics of learning curves over seeds (pure numpy): final return, area under the curve,
bootstrap confidence intervals and the comparison of two algorithms.

Conventions. A *curve* array is ``[seeds, evaluations]`` (more leading axes are allowed where
said); ``env_steps`` is the matching ``[evaluations]`` axis. A per-seed *score* is one number
per seed. Non-finite values (NaN) are *missing*: a seed's value bias is NaN at an evaluation
where no step qualified (docs/algorithm.md#value-bias); the bootstrap and the tests leave them out, so each mean
is over the seeds present. Every random draw comes from a ``numpy.random.Generator`` seeded
by the caller, so the same inputs give the same intervals.

The intervals are percentile bootstrap intervals (Efron & Tibshirani 1993, §13.3) of the mean
over seeds: resample the seeds with replacement, take the mean, read the (1 − level)/2 and
(1 + level)/2 quantiles of the resampled means. With 10 seeds such an interval covers the
true mean less often than ``level`` says (about 90 % at a nominal 95 % for normal data; 93 % with
30 seeds), and with fewer than 5 seeds it is far too narrow. Welch's t-test (Welch 1947) is
reported beside it as a second opinion.

The robust aggregates follow Agarwal et al. 2021 ("Deep RL at the edge of the statistical
precipice", the ``rliable`` package): the interquartile mean (IQM) of per-seed scores, its
*stratified* percentile-bootstrap interval (seeds resampled within each task), performance
profiles (the fraction of runs whose normalised score exceeds τ) with bootstrap bands. A
difference of IQMs is tested by a permutation test, and the p-values of one task's comparisons
are Holm–Bonferroni adjusted (Holm 1979). ``summary_table`` and ``iqm_table`` build the tables.
"""

from __future__ import annotations

import dataclasses
import functools
import itertools
import math
import warnings
import zlib
from typing import Any, Iterable, Sequence

import numpy as np

__all__ = ["Estimate", "Comparison", "IqmComparison", "final_window", "final_return", "normalised_auc", "moving_average",
           "bootstrap_ci", "compare_means", "welch_p_value", "student_t_sf", "make_rng", "summary_table", "iqm",
           "stratified_bootstrap", "iqm_ci", "compare_iqm", "compare_iqm_gaps", "permutation_p_value", "holm", "minmax_normalise",
           "performance_profile", "CLOCKS", "matched_budget", "matched_scores", "iqm_table", "profile_scores", "common_env_step", "protocol_table"]

# Elements of the [resamples, columns] matrix of bootstrap means built at once (32 MB of float64).
_CHUNK_ELEMENTS = 1 << 22


@dataclasses.dataclass(frozen=True)
class Estimate:
    """A mean over seeds with its bootstrap interval; arrays when computed per column."""

    mean: Any
    low: Any
    high: Any
    n: Any  # seeds present (finite values) behind the mean


@dataclasses.dataclass(frozen=True)
class Comparison:
    """``mean(a) − mean(b)`` with its bootstrap interval; ``significant`` when the interval excludes 0."""

    diff: float
    low: float
    high: float
    significant: bool
    p_welch: float  # two-sided Welch t-test p-value; NaN where undefined (fewer than 2 seeds, no spread)


@dataclasses.dataclass(frozen=True)
class IqmComparison:
    """``iqm(a) − iqm(b)`` with its percentile-bootstrap interval (each group resampled on its own) and the
    two-sided p-value of the permutation test of that difference (``permutation_p_value``)."""

    diff: float
    low: float
    high: float
    p: float


def make_rng(seed: int, *names: str) -> np.random.Generator:
    """A Generator seeded by ``seed`` and the ``names`` (e.g. env, algo, metric), so one estimate's
    draws do not depend on which other estimates were computed before it."""
    return np.random.default_rng([seed, *(zlib.crc32(name.encode()) for name in names)])


# --------------------------------------------------------------------------- per-seed scores


def final_window(evaluations: int, k: int = 10) -> int:
    """How many of a curve's last evaluations its final return averages: ``k``, but no more than
    the last tenth of the curve (and at least one), so that a short run's "final" return is its
    end and not the mean of its whole curve, warm-up included. At the paper protocol's 2,000
    evaluations (1M steps, one every 500) it is ``k``; at 10 evaluations, the last one."""
    if k < 1:
        raise ValueError(f"k: must be at least 1; got {k}")
    return max(1, min(k, evaluations // 10))


def final_return(curves: np.ndarray, k: int = 10) -> np.ndarray:
    """Per-seed final return: the mean of the last ``final_window(evaluations, k)`` evaluations.

    ``curves`` is ``[..., evaluations]``; returns ``[...]``.
    """
    curves = np.asarray(curves, dtype=float)
    window = final_window(curves.shape[-1], k)
    if curves.shape[-1] == 0:
        raise ValueError("final_return: the curves hold no evaluation")
    return curves[..., -window:].mean(axis=-1)


def normalised_auc(env_steps: Sequence[float], curves: np.ndarray) -> np.ndarray:
    """Per-seed normalised area under the curve: the trapezoid-rule integral of the return over
    env steps divided by the span of env steps, i.e. the step-weighted mean return over training
    (in return units, so comparable across budgets). A single evaluation gives its own value.

    ``curves`` is ``[..., evaluations]`` over the strictly increasing ``env_steps``; returns ``[...]``.
    """
    x = np.asarray(env_steps, dtype=float)
    y = np.asarray(curves, dtype=float)
    if x.ndim != 1 or x.size == 0 or y.shape[-1] != x.size:
        raise ValueError(f"normalised_auc: env_steps {x.shape} do not match the curves' last axis {y.shape}")
    if np.any(np.diff(x) <= 0):
        raise ValueError("normalised_auc: env_steps must be strictly increasing")
    if x.size == 1:
        return y[..., 0]
    area = np.sum(np.diff(x) * (y[..., 1:] + y[..., :-1]) / 2.0, axis=-1)
    return area / (x[-1] - x[0])


def moving_average(curves: Any, window: int) -> np.ndarray:
    """Trailing moving average along the last axis: at evaluation j the mean of the values at
    j − window + 1 … j (fewer at the start), missing values left out (NaN where all are)."""
    y = np.asarray(curves, dtype=float)
    if window < 1:
        raise ValueError(f"window: must be at least 1; got {window}")
    if window == 1:
        return y.copy()
    present = np.isfinite(y)
    zero = np.zeros(y.shape[:-1] + (1,))
    sums = np.concatenate([zero, np.cumsum(np.where(present, y, 0.0), axis=-1)], axis=-1)
    counts = np.concatenate([zero, np.cumsum(present, axis=-1)], axis=-1)
    end = np.arange(1, y.shape[-1] + 1)
    start = np.maximum(end - window, 0)
    n = counts[..., end] - counts[..., start]
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(n > 0, (sums[..., end] - sums[..., start]) / n, np.nan)


# --------------------------------------------------------------------------- bootstrap


def _bootstrap_means(values: np.ndarray, n_boot: int, rng: np.random.Generator) -> np.ndarray:
    """``[n_boot, columns]`` means of seeds resampled with replacement (rows of ``values`` = seeds).

    A resample is a multinomial count vector over the seeds, so the means of every column come
    out of one matrix product; missing values are left out of both the sum and the count.
    """
    n = values.shape[0]
    counts = rng.multinomial(n, np.full(n, 1.0 / n), size=n_boot).astype(float)
    present = np.isfinite(values)
    filled = np.where(present, values, 0.0)
    out = np.empty((n_boot, values.shape[1]))
    step = max(1, _CHUNK_ELEMENTS // n_boot)
    for start in range(0, values.shape[1], step):
        cols = slice(start, start + step)
        with np.errstate(invalid="ignore", divide="ignore"):
            seeds = n if present[:, cols].all() else counts @ present[:, cols]  # resampled seeds present
            out[:, cols] = (counts @ filled[:, cols]) / seeds
    return out


def _quantiles(samples: np.ndarray, level: float) -> tuple[np.ndarray, np.ndarray]:
    """The (1 − level)/2 and (1 + level)/2 quantiles of ``samples`` [n, columns] along axis 0,
    NaNs left out (NaN where a column has none): numpy's default linear interpolation between
    order statistics, as ``np.nanpercentile``, but vectorised over the columns."""
    qs = (0.5 * (1.0 - level), 0.5 * (1.0 + level))
    ordered = np.sort(samples, axis=0)  # NaNs sort last
    count = np.sum(~np.isnan(samples), axis=0)
    out = []
    for q in qs:
        pos = np.maximum(count - 1, 0) * q
        below = np.floor(pos).astype(int)
        above = np.minimum(below + 1, np.maximum(count - 1, 0))
        low_value = np.take_along_axis(ordered, below[None], axis=0)[0]
        high_value = np.take_along_axis(ordered, above[None], axis=0)[0]
        value = low_value + (pos - below) * (high_value - low_value)
        out.append(np.where(count > 0, value, np.nan))
    return out[0], out[1]


def _check_level(level: float, n_boot: int) -> None:
    if not 0.0 < level < 1.0:
        raise ValueError(f"level: must be in (0, 1); got {level}")
    if n_boot < 1:
        raise ValueError(f"n_boot: must be at least 1; got {n_boot}")


def _as_columns(values: Any) -> tuple[np.ndarray, tuple[int, ...]]:
    """``values`` as ``[seeds, columns]`` and the shape of the trailing axes."""
    values = np.asarray(values, dtype=float)
    if values.ndim == 0 or values.shape[0] == 0:
        raise ValueError("need at least one seed (a leading axis of length >= 1)")
    return values.reshape(values.shape[0], -1), values.shape[1:]


def _nanmean(values: np.ndarray) -> np.ndarray:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # "mean of empty slice": NaN
        return np.nanmean(values, axis=0)


def bootstrap_ci(values: Any, *, level: float = 0.95, n_boot: int = 10_000,
                 rng: np.random.Generator | None = None) -> Estimate:
    """The mean over seeds (axis 0) and its percentile-bootstrap interval, for every trailing column.

    ``values`` is ``[seeds]`` (floats come back) or ``[seeds, ...]`` (arrays of the trailing shape
    come back, e.g. a band per evaluation). Missing values are left out; a column with none
    present gives NaN. ``rng`` defaults to ``make_rng(0)``.
    """
    _check_level(level, n_boot)
    columns, shape = _as_columns(values)
    rng = make_rng(0) if rng is None else rng
    low, high = _quantiles(_bootstrap_means(columns, n_boot, rng), level)
    est = [_nanmean(columns), low, high, np.isfinite(columns).sum(axis=0)]
    if not shape:
        return Estimate(float(est[0][0]), float(est[1][0]), float(est[2][0]), int(est[3][0]))
    return Estimate(*(x.reshape(shape) for x in est))


def compare_means(a: Any, b: Any, *, level: float = 0.95, n_boot: int = 10_000,
                  rng: np.random.Generator | None = None) -> Comparison:
    """``mean(a) − mean(b)`` of two independent groups of per-seed scores, with a percentile-bootstrap
    interval (each group resampled on its own) and the Welch t-test p-value.

    The difference counts as significant when the interval excludes 0. Missing values are left out.
    """
    _check_level(level, n_boot)
    a, b = (_finite(np.asarray(x, dtype=float).ravel()) for x in (a, b))
    if a.size == 0 or b.size == 0:
        raise ValueError("compare_means: each group needs at least one finite value")
    rng = make_rng(0) if rng is None else rng
    diffs = _bootstrap_means(a[:, None], n_boot, rng) - _bootstrap_means(b[:, None], n_boot, rng)
    low, high = (float(x[0]) for x in _quantiles(diffs, level))
    return Comparison(diff=float(a.mean() - b.mean()), low=low, high=high,
                      significant=bool(low > 0.0 or high < 0.0), p_welch=welch_p_value(a, b))


def _finite(x: np.ndarray) -> np.ndarray:
    return x[np.isfinite(x)]


# --------------------------------------------------------------------------- Welch's t-test


def welch_p_value(a: Any, b: Any) -> float:
    """Two-sided p-value of Welch's unequal-variance t-test of mean(a) = mean(b) (Welch 1947):
    t = (ā − b̄) / √(s²ₐ/nₐ + s²_b/n_b) on the Welch–Satterthwaite degrees of freedom.

    NaN where the test is undefined: a group with fewer than 2 finite values, or no spread in either.
    """
    a, b = (_finite(np.asarray(x, dtype=float).ravel()) for x in (a, b))
    if a.size < 2 or b.size < 2:
        return math.nan
    va, vb = a.var(ddof=1) / a.size, b.var(ddof=1) / b.size
    if va + vb == 0.0:
        return math.nan
    t = (a.mean() - b.mean()) / math.sqrt(va + vb)
    df = (va + vb) ** 2 / (va ** 2 / (a.size - 1) + vb ** 2 / (b.size - 1))
    return 2.0 * student_t_sf(float(abs(t)), float(df))


def student_t_sf(t: float, df: float) -> float:
    """P(T > t) for Student's t with ``df`` degrees of freedom, t ≥ 0:
    ½ · I_{df/(df+t²)}(df/2, ½), with I the regularised incomplete beta function."""
    if t < 0:
        raise ValueError("student_t_sf: t must be >= 0")
    return 0.5 * _incomplete_beta(df / (df + t * t), df / 2.0, 0.5)


def _incomplete_beta(x: float, a: float, b: float) -> float:
    """The regularised incomplete beta function I_x(a, b) by its continued fraction (modified Lentz;
    Numerical Recipes, 3rd ed., §6.4), using I_x(a, b) = 1 − I_{1−x}(b, a) where it converges faster."""
    if x <= 0.0:
        return 0.0
    if x >= 1.0:
        return 1.0
    if x > (a + 1.0) / (a + b + 2.0):
        return 1.0 - _incomplete_beta(1.0 - x, b, a)
    log_front = math.lgamma(a + b) - math.lgamma(a) - math.lgamma(b) + a * math.log(x) + b * math.log1p(-x)
    return math.exp(log_front) * _beta_continued_fraction(x, a, b) / a


def _beta_continued_fraction(x: float, a: float, b: float, *, eps: float = 1e-15, max_terms: int = 500) -> float:
    tiny = 1e-300
    c, d = 1.0, 1.0 - (a + b) * x / (a + 1.0)
    d = 1.0 / (d if abs(d) > tiny else tiny)
    h = d
    for m in range(1, max_terms + 1):
        for numerator in (m * (b - m) * x / ((a + 2 * m - 1) * (a + 2 * m)),
                          -(a + m) * (a + b + m) * x / ((a + 2 * m) * (a + 2 * m + 1))):
            d = 1.0 + numerator * d
            d = 1.0 / (d if abs(d) > tiny else tiny)
            c = 1.0 + numerator / c
            c = c if abs(c) > tiny else tiny
            h *= d * c
        if abs(d * c - 1.0) < eps:
            return h
    raise ArithmeticError(f"incomplete beta: no convergence for x={x}, a={a}, b={b}")


# --------------------------------------------------------------------------- robust aggregates (rliable)


def iqm(values: Any, axis: int = -1) -> Any:
    """Interquartile mean along ``axis``: the mean of what is left after dropping the ⌊n/4⌋ smallest and
    the ⌊n/4⌋ largest of the n values (of 10 seeds, the middle 6), as ``scipy.stats.trim_mean(values, 0.25)``
    and rliable's ``aggregate_iqm``; below 4 values the plain mean. The values must be finite."""
    x = np.sort(np.asarray(values, dtype=float), axis=axis)
    n = x.shape[axis]
    if n == 0:
        raise ValueError("iqm: no values")
    cut = n // 4
    return np.take(x, np.arange(cut, n - cut), axis=axis).mean(axis=axis)


def _strata(strata: Sequence[Any]) -> list[np.ndarray]:
    """Each stratum's finite values as a flat array; ValueError where there is no stratum or one is empty."""
    out = [_finite(np.asarray(s, dtype=float).ravel()) for s in strata]
    if not out or any(s.size == 0 for s in out):
        raise ValueError("each stratum (one task's per-seed scores) needs at least one finite value")
    return out


def stratified_bootstrap(strata: Sequence[Any], statistic, *, n_boot: int, rng: np.random.Generator) -> np.ndarray:
    """``statistic`` of ``n_boot`` stratified resamples (rliable's ``StratifiedBootstrap``): each stratum
    (one task's per-seed scores) resampled with replacement on its own, to its own size. ``statistic``
    takes the list of resampled strata, each ``[n_boot, n_i]``, and returns ``[n_boot, ...]``."""
    strata = _strata(strata)
    return np.asarray(statistic([s[rng.integers(0, s.size, size=(n_boot, s.size))] for s in strata]))


def _pooled_iqm(strata: Sequence[np.ndarray]) -> Any:
    return iqm(np.concatenate(strata, axis=-1), axis=-1)


def iqm_ci(*strata: Any, level: float = 0.95, n_boot: int = 10_000, rng: np.random.Generator | None = None) -> Estimate:
    """The IQM of the pooled per-seed scores of one task (``iqm_ci(scores)``) or several
    (``iqm_ci(*tasks)``, scores normalised to pool them: ``minmax_normalise``), and its stratified
    percentile-bootstrap interval; ``Estimate.mean`` holds the IQM. Missing values are left out."""
    _check_level(level, n_boot)
    strata = _strata(strata)
    rng = make_rng(0) if rng is None else rng
    boot = stratified_bootstrap(strata, _pooled_iqm, n_boot=n_boot, rng=rng)
    low, high = _quantiles(boot[:, None], level)
    return Estimate(float(_pooled_iqm(strata)), float(low[0]), float(high[0]), int(sum(s.size for s in strata)))


@functools.lru_cache(maxsize=2)
def _combinations(n: int, k: int) -> np.ndarray:
    """Every k-subset of range(n) as the rows of a read-only [C(n, k), k] index array."""
    rows = np.fromiter(itertools.chain.from_iterable(itertools.combinations(range(n), k)), dtype=np.int64)
    rows = rows.reshape(-1, k)
    rows.setflags(write=False)
    return rows


def permutation_p_value(a: Any, b: Any, *, statistic=iqm, max_exact: int = 200_000, n_perm: int = 20_000,
                        rng: np.random.Generator | None = None) -> float:
    """Two-sided permutation test of ``statistic(a) − statistic(b)`` = 0 (Good 2005, §3): the share of
    the splits of the pooled values into groups of the two sizes whose |difference| is at least the
    observed one. Exact over every split when there are at most ``max_exact`` (10 seeds against 10:
    184,756); else ``n_perm`` random splits, p = (1 + hits) / (1 + n_perm). ``statistic(x, axis=-1)``
    reduces the last axis. Missing values are left out; NaN where a group has none."""
    a, b = (_finite(np.asarray(x, dtype=float).ravel()) for x in (a, b))
    if a.size == 0 or b.size == 0:
        return math.nan
    pooled, n, na = np.concatenate([a, b]), a.size + b.size, a.size
    observed = abs(float(statistic(a, axis=-1)) - float(statistic(b, axis=-1)))
    exact = math.comb(n, na) <= max_exact
    if exact:
        first = _combinations(n, na)
    else:
        rng = make_rng(0) if rng is None else rng
        first = np.argsort(rng.random((n_perm, n)), axis=1)[:, :na]
    rest = np.ones((len(first), n), bool)
    rest[np.arange(len(first))[:, None], first] = False
    others = np.nonzero(rest)[1].reshape(len(first), n - na)
    diffs = np.abs(statistic(pooled[first], axis=-1) - statistic(pooled[others], axis=-1))
    # the same split in another order can differ from the observed value in its last bits
    hits = int(np.sum(diffs >= observed - 1e-12 * max(1.0, float(np.max(np.abs(pooled))))))
    return hits / len(first) if exact else (hits + 1) / (n_perm + 1)


def compare_iqm(a: Any, b: Any, *, level: float = 0.95, n_boot: int = 10_000,
                rng: np.random.Generator | None = None, **permutation: Any) -> IqmComparison:
    """``iqm(a) − iqm(b)`` of two independent groups of per-seed scores, its percentile-bootstrap
    interval (each group resampled on its own: rliable's ``StratifiedIndependentBootstrap`` on one task)
    and the permutation test's p-value (``permutation`` goes to ``permutation_p_value``)."""
    _check_level(level, n_boot)
    a, b = _strata([a, b])
    rng = make_rng(0) if rng is None else rng
    diffs = stratified_bootstrap([a], _pooled_iqm, n_boot=n_boot, rng=rng) - stratified_bootstrap(
        [b], _pooled_iqm, n_boot=n_boot, rng=rng)
    low, high = (float(x[0]) for x in _quantiles(diffs[:, None], level))
    return IqmComparison(diff=float(iqm(a) - iqm(b)), low=low, high=high,
                         p=permutation_p_value(a, b, rng=rng, **permutation))


def compare_iqm_gaps(a1: Any, b1: Any, a2: Any, b2: Any, *, level: float = 0.95, n_boot: int = 10_000,
                     rng: np.random.Generator | None = None) -> Estimate:
    """How far two settings disagree on one comparison: ``(iqm(a1) − iqm(b1)) − (iqm(a2) − iqm(b2))``
    (e.g. APAA − SAC-t under one protocol against the same under another), with its percentile-bootstrap
    interval, each of the four independent groups of per-seed scores resampled on its own.
    ``Estimate.mean`` holds the difference of the two gaps; ``n`` the seeds behind it."""
    _check_level(level, n_boot)
    groups = _strata([a1, b1, a2, b2])
    rng = make_rng(0) if rng is None else rng
    boot = [stratified_bootstrap([g], _pooled_iqm, n_boot=n_boot, rng=rng) for g in groups]
    gaps = (boot[0] - boot[1]) - (boot[2] - boot[3])
    low, high = (float(x[0]) for x in _quantiles(gaps[:, None], level))
    mean = float((iqm(groups[0]) - iqm(groups[1])) - (iqm(groups[2]) - iqm(groups[3])))
    return Estimate(mean, low, high, int(sum(g.size for g in groups)))


def holm(p_values: Any) -> np.ndarray:
    """Holm–Bonferroni adjusted p-values of one family of tests (Holm 1979): the i-th smallest of m
    p-values becomes max over j ≤ i of min(1, (m − j + 1)·p₍ⱼ₎), so that rejecting where the adjusted
    p is below α holds the family-wise error rate at α. NaN stays NaN and does not count in m."""
    p = np.asarray(p_values, dtype=float)
    if np.any((p < 0) | (p > 1)):
        raise ValueError(f"p_values: must be in [0, 1]; got {p.tolist()}")
    out = np.full(p.shape, np.nan)
    present = np.isfinite(p)
    m = int(present.sum())
    order = np.argsort(p[present], kind="stable")
    adjusted = np.maximum.accumulate(np.minimum(1.0, (m - np.arange(m)) * p[present][order]))
    values = np.empty(m)
    values[order] = adjusted
    out[present] = values
    return out


def minmax_normalise(groups: dict[Any, Any], low: float | None = None, high: float | None = None) -> dict[Any, np.ndarray]:
    """Each group's scores as (x − low) / (high − low). By default ``low`` and ``high`` are the smallest
    and largest finite score of all the groups (one task's runs of every algorithm): the task's worst run
    scores 0 and its best 1. Pass a random policy's score as ``low`` and a reference score as ``high``
    for a rule fixed across grids."""
    values = [np.asarray(v, dtype=float) for v in groups.values()]
    finite = np.concatenate([_finite(v.ravel()) for v in values]) if values else np.zeros(0)
    low = float(finite.min()) if low is None and finite.size else low
    high = float(finite.max()) if high is None and finite.size else high
    if low is None or high is None or not high > low:
        raise ValueError(f"minmax_normalise: need high > low to normalise; got low={low}, high={high}")
    return {key: (np.asarray(v, dtype=float) - low) / (high - low) for key, v in groups.items()}


def performance_profile(*strata: Any, taus: Any, level: float = 0.95, n_boot: int = 2_000,
                        rng: np.random.Generator | None = None) -> Estimate:
    """The performance profile of one algorithm over tasks (rliable's score distribution): at each τ of
    ``taus`` the fraction of runs whose normalised score exceeds τ, each task weighted equally (the mean
    over tasks of its runs' fraction), with a stratified percentile-bootstrap band; arrays ``[len(taus)]``.
    ``strata`` are the tasks' per-seed normalised scores; missing values are left out."""
    _check_level(level, n_boot)
    strata = _strata(strata)
    taus = np.asarray(taus, dtype=float)
    rng = make_rng(0) if rng is None else rng

    def fraction(groups):
        return np.mean([np.mean(g[..., None] > taus, axis=-2) for g in groups], axis=0)

    low, high = _quantiles(stratified_bootstrap(strata, fraction, n_boot=n_boot, rng=rng), level)
    return Estimate(fraction(strata), low, high, np.full(taus.shape, sum(s.size for s in strata)))


# --------------------------------------------------------------------------- the comparison table


def summary_table(cells: Iterable[Any], *, reference: str = "apaa", k: int = 10, level: float = 0.95,
                  n_boot: int = 10_000, seed: int = 0) -> list[dict[str, Any]]:
    """One row per (env, algo): final return (``final_window``: the last ``k`` evaluations, at most
    the last tenth of them) and normalised AUC, each the
    mean over seeds with its bootstrap interval, and — for algorithms other than ``reference`` in an
    env where the reference ran — the reference's difference from it (reference − algo), its
    interval, whether it is significant, and the Welch p-value. No correction for multiple tests.
    Where the two runs end at different env steps (one unfinished), the difference compares both
    at the shorter one's budget, their evaluations up to it (``compared_at``, the env steps of that
    budget; the row's own final and AUC stay those of its whole run).

    ``cells`` are objects with ``env``, ``algo``, ``env_steps`` and ``eval_return`` [seeds, evals]
    (``apaa_jax.analysis.results.CellResult``), in the order the rows should come.
    """
    cells = list(cells)
    by_key = {(c.env, c.algo): c for c in cells}

    def scores(c, budget=None):
        steps, curves = np.asarray(c.env_steps), np.asarray(c.eval_return)
        if budget is not None:
            keep = steps <= budget
            steps, curves = steps[keep], curves[..., keep]
        return dict(final=final_return(curves, k), auc=normalised_auc(steps, curves))

    rows = []
    for c in cells:
        row: dict[str, Any] = dict(env=c.env, algo=c.algo, seeds=int(np.shape(c.eval_return)[0]),
                                   env_steps=int(c.env_steps[-1]), evaluations=len(c.env_steps))
        ref_cell = by_key.get((c.env, reference)) if c.algo != reference else None
        row["reference"] = reference if ref_cell else None
        budget = min(int(ref_cell.env_steps[-1]), row["env_steps"]) if ref_cell else None
        row["compared_at"] = budget
        own, ref = scores(c), (scores(ref_cell, budget) if ref_cell else None)
        compared = scores(c, budget) if ref_cell else None
        for metric, values in own.items():
            est = bootstrap_ci(values, level=level, n_boot=n_boot, rng=make_rng(seed, c.env, c.algo, metric))
            row.update({metric: est.mean, f"{metric}_low": est.low, f"{metric}_high": est.high})
            cmp = (compare_means(ref[metric], compared[metric], level=level, n_boot=n_boot,
                                 rng=make_rng(seed, c.env, reference, c.algo, metric)) if ref else None)
            row.update(_comparison_fields(metric, cmp))
        rows.append(row)
    return rows


def _comparison_fields(metric: str, cmp: Comparison | None) -> dict[str, Any]:
    """The table columns of one comparison; None throughout where there is none (the reference itself)."""
    names = ("diff", "diff_low", "diff_high", "significant", "p_welch")
    values = (cmp.diff, cmp.low, cmp.high, cmp.significant, cmp.p_welch) if cmp else (None,) * len(names)
    return {f"{metric}_{name}": value for name, value in zip(names, values)}


# --------------------------------------------------------------------------- matched budgets and the IQM table

CLOCKS = ("env_steps", "wall_s")  # what a matched budget is counted in: env steps per seed, or the run's seconds


def _clock(cell: Any, clock: str) -> np.ndarray:
    if clock not in CLOCKS:
        raise ValueError(f"clock: must be one of {', '.join(CLOCKS)}; got {clock!r}")
    return np.asarray(getattr(cell, clock), dtype=float)


def _clocked(cell: Any, clock: str) -> bool:
    """Does ``cell`` have a usable ``clock``: finite and strictly increasing at every evaluation?"""
    x = _clock(cell, clock)
    return x.size > 0 and bool(np.all(np.isfinite(x))) and bool(np.all(np.diff(x) > 0))


def matched_budget(cells: Iterable[Any], clock: str = "env_steps") -> dict[str, float]:
    """Per env, the budget every one of its cells reached: the smallest last value of ``clock`` (env
    steps per seed, or the run's wall-clock seconds at its evaluations) over the env's cells. Cells
    without a usable clock (``wall_s`` missing or not increasing) take no part."""
    budgets: dict[str, float] = {}
    for c in cells:
        if _clocked(c, clock):
            end = float(_clock(c, clock)[-1])
            budgets[c.env] = min(budgets.get(c.env, end), end)
    return budgets


def matched_scores(cells: Iterable[Any], clock: str = "env_steps", *, k: int = 10,
                   budgets: dict[str, float] | None = None) -> dict[tuple[str, str], dict]:
    """Per (env, algo), the per-seed final return (``final_return``) and normalised AUC of the cell's
    evaluations up to its env's ``matched_budget`` (or the given ``budgets``, per env), with the AUC taken
    over ``clock`` (the step-weighted or the time-weighted mean return); ``budget`` and ``evaluations`` say
    what was used. A cell with no evaluation within the budget, or without the clock, is left out."""
    cells = list(cells)
    budgets = matched_budget(cells, clock) if budgets is None else budgets
    out = {}
    for c in cells:
        if c.env not in budgets or not _clocked(c, clock):
            continue
        x = _clock(c, clock)
        keep = x <= budgets[c.env]
        if not keep.any():
            continue
        curves = np.asarray(c.eval_return, dtype=float)[..., keep]
        out[(c.env, c.algo)] = dict(final=final_return(curves, k), auc=normalised_auc(x[keep], curves),
                                    budget=budgets[c.env], evaluations=int(keep.sum()))
    return out


def iqm_table(cells: Iterable[Any], *, reference: str = "apaa", clock: str = "env_steps", k: int = 10,
              level: float = 0.95, n_boot: int = 10_000, seed: int = 0,
              metrics: Sequence[str] = ("final", "auc")) -> list[dict[str, Any]]:
    """One row per (env, algo) at the env's matched budget (``matched_scores``): final return and
    normalised AUC (or only those of ``metrics``), each the IQM over seeds with its stratified bootstrap
    interval (``iqm_ci``), and for algorithms other than ``reference`` the reference's IQM difference
    (reference − algo, ``compare_iqm``) with its interval, the permutation test's p and that p
    Holm-adjusted over the env's baselines (``holm``, one family per env and metric); ``significant``
    where the adjusted p < 1 − level."""
    unknown = [m for m in metrics if m not in ("final", "auc")]
    if unknown or not metrics:
        raise ValueError(f"metrics: each must be final or auc; got {list(metrics)}")
    scores = matched_scores(cells, clock, k=k)
    rows = []
    for (env, algo), s in scores.items():
        ref = scores.get((env, reference)) if algo != reference else None
        row: dict[str, Any] = dict(env=env, algo=algo, seeds=int(np.size(s["final"])), clock=clock,
                                   budget=s["budget"], evaluations=s["evaluations"], reference=reference if ref else None)
        for metric in metrics:
            est = iqm_ci(s[metric], level=level, n_boot=n_boot, rng=make_rng(seed, env, algo, metric, clock))
            row.update({f"{metric}_iqm": est.mean, f"{metric}_low": est.low, f"{metric}_high": est.high})
            cmp = (compare_iqm(ref[metric], s[metric], level=level, n_boot=n_boot,
                               rng=make_rng(seed, env, reference, algo, metric, clock)) if ref else None)
            row.update({f"{metric}_diff": cmp.diff if cmp else None, f"{metric}_diff_low": cmp.low if cmp else None,
                        f"{metric}_diff_high": cmp.high if cmp else None, f"{metric}_p": cmp.p if cmp else None})
        rows.append(row)
    for env in dict.fromkeys(r["env"] for r in rows):
        family = [r for r in rows if r["env"] == env and r["reference"]]
        for metric in metrics:
            adjusted = holm([r[f"{metric}_p"] for r in family])
            for r, p in zip(family, adjusted):
                r[f"{metric}_p_holm"] = float(p)
                r[f"{metric}_significant"] = bool(p < 1.0 - level)
    for r in rows:
        for metric in metrics:
            r.setdefault(f"{metric}_p_holm", None)
            r.setdefault(f"{metric}_significant", None)
    return rows


def profile_scores(cells: Iterable[Any], clock: str = "env_steps", metric: str = "final", *,
                   k: int = 10) -> dict[str, list[np.ndarray]]:
    """Per algorithm, its per-seed ``metric`` (``final`` or ``auc``) at each env's matched budget,
    min-max normalised per env over the runs of every algorithm there (``minmax_normalise``): one
    array per env it ran, in the order of the envs. An env whose runs all score the same is left out."""
    scores = matched_scores(cells, clock, k=k)
    out: dict[str, list[np.ndarray]] = {}
    for env in dict.fromkeys(env for env, _ in scores):
        groups = {algo: s[metric] for (e, algo), s in scores.items() if e == env}
        try:
            normalised = minmax_normalise(groups)
        except ValueError:
            continue
        for algo, values in normalised.items():
            out.setdefault(algo, []).append(values)
    return out


def common_env_step(cells: Iterable[Any]) -> float:
    """The largest env step at which every one of ``cells`` has an evaluation: where runs evaluated on
    different schedules (e.g. two protocols) are compared at the same env steps, each at its own evaluation."""
    steps = None
    for c in cells:
        these = set(np.asarray(c.env_steps, dtype=float).tolist())
        steps = these if steps is None else steps & these
    if not steps:
        raise ValueError("the cells share no evaluation's env step")
    return max(steps)


def protocol_table(protocols: dict[str, Sequence[Any]], env: str, *, reference: str = "apaa", baseline: str = "sac_t",
                   at: float | None = None, k: int = 10, level: float = 0.95, n_boot: int = 10_000,
                   seed: int = 0) -> dict[str, Any]:
    """``reference`` − ``baseline`` on ``env`` under each of several protocols (``{label: cells}``, e.g. the
    paper protocol's and the throughput regime's runs), every cell cut at the same env steps per seed
    (``at``; default ``common_env_step`` of them all): per protocol the two final returns' IQMs with their
    intervals (``iqm_ci``) and the IQM difference with its interval and permutation p (``compare_iqm``);
    then, for each protocol after the first, how far its difference is from the first's
    (``compare_iqm_gaps``). One test per protocol, so no adjustment."""
    chosen = {name: {c.algo: c for c in cells if c.env == env and c.algo in (reference, baseline)}
              for name, cells in protocols.items()}
    for name, by_algo in chosen.items():
        missing = [a for a in (reference, baseline) if a not in by_algo]
        if missing:
            raise ValueError(f"protocol {name!r}: no {env} cell of {', '.join(missing)}")
    at = common_env_step([c for by_algo in chosen.values() for c in by_algo.values()]) if at is None else float(at)
    rows, finals = [], {}
    for name, by_algo in chosen.items():
        scores = matched_scores(by_algo.values(), k=k, budgets={env: at})
        if len(scores) < 2:
            raise ValueError(f"protocol {name!r}: a cell has no evaluation within {at:,.0f} env steps")
        ref, base = (scores[(env, a)] for a in (reference, baseline))
        last = {a: float(np.asarray(by_algo[a].env_steps, dtype=float)[np.asarray(by_algo[a].env_steps) <= at][-1])
                for a in (reference, baseline)}
        finals[name] = (ref["final"], base["final"])
        row: dict[str, Any] = dict(protocol=name, env=env, budget=at, last_evaluation=min(last.values()),
                                   evaluations=min(ref["evaluations"], base["evaluations"]),
                                   seeds=int(min(np.size(ref["final"]), np.size(base["final"]))))
        for algo, s in ((reference, ref), (baseline, base)):
            est = iqm_ci(s["final"], level=level, n_boot=n_boot, rng=make_rng(seed, name, env, algo))
            row[algo] = dict(iqm=est.mean, low=est.low, high=est.high)
        cmp = compare_iqm(ref["final"], base["final"], level=level, n_boot=n_boot,
                          rng=make_rng(seed, name, env, reference, baseline))
        row["diff"] = dict(diff=cmp.diff, low=cmp.low, high=cmp.high, p=cmp.p)
        rows.append(row)
    names = list(chosen)
    gaps = []
    for name in names[1:]:
        est = compare_iqm_gaps(*finals[name], *finals[names[0]], level=level, n_boot=n_boot,
                               rng=make_rng(seed, name, names[0], env))
        gaps.append(dict(protocol=name, against=names[0], diff=est.mean, low=est.low, high=est.high))
    return dict(env=env, reference=reference, baseline=baseline, budget=at, level=level, k=k, rows=rows, gaps=gaps)
