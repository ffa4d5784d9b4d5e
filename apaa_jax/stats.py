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
"""

from __future__ import annotations

import dataclasses
import math
import warnings
import zlib
from typing import Any, Iterable, Sequence

import numpy as np

__all__ = ["Estimate", "Comparison", "final_window", "final_return", "normalised_auc", "moving_average", "bootstrap_ci",
           "compare_means", "welch_p_value", "student_t_sf", "make_rng", "summary_table"]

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
    (``apaa_jax.results.CellResult``), in the order the rows should come.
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
