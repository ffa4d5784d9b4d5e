"""The paper's comparison figures and table from loaded results (``apaa_jax.analysis.results.load_results``).

* Fig. 2 ``learning_curves``: evaluation return against env steps, the mean over seeds and its
  bootstrap confidence band, every algorithm, one panel per env;
* Fig. 3 ``apaa_vs_sac_t``: the same for APAA and SAC-t only;
* Fig. 5 ``value_bias``: the value bias (mean Q − discounted return-to-go, docs/algorithm.md#value-bias) over
  training, zero marked, so over- and under-estimation read off directly; ``value_bias(cells, soft=True)``
  the same against the soft return-to-go (each algorithm's own entropy term added); both from the
  evaluation episodes, which start from reset states;
* Fig. 5 as the paper draws it, ``q_estimate``: from (state, action) pairs the collector visited (the
  buffer-state bias, ``buffer_bias=true``), each algorithm's Q estimate and true Q over training;
* ``performance_profiles``: the fraction of runs above each normalised score τ, every algorithm over
  the envs, at matched env steps and at matched wall-clock (``apaa_jax.analysis.stats.profile_scores``);
* ``mechanism``: APAA's Γ, Λ, k_t, critic gap Q2 − Q1 and the lift of its pairwise Q above min(Q1, Q2)
  over training, one line per seed, beside its value bias;
* the tables: ``apaa_jax.analysis.stats.summary_table`` (means, Welch) rendered by ``table_markdown``, and
  ``apaa_jax.analysis.stats.iqm_table`` (IQM, stratified bootstrap, Holm-adjusted permutation p) by ``iqm_markdown``;
* ``time_to_return_figure``: evaluation return against wall-clock seconds from launch, one line
  per run of ``experiments/time_to_return.py`` (issue 9's curves).

Each algorithm keeps one colour everywhere and each line carries its name at its right end: the
label and colour of its registration (``apaa_jax.agents.Algorithm``), or for one that names no
colour the next of a fallback cycle.
Figures are ``matplotlib.figure.Figure`` objects drawn without pyplot (Agg canvas, no global
state); matplotlib is imported only here, when a figure is made. ``write_figures`` writes the
PNGs with a CSV of the plotted numbers beside each, and the table as CSV and Markdown.
"""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path
from typing import Any, Collection, Iterable, Sequence

import numpy as np

from apaa_jax import agents
from apaa_jax.analysis import stats
from apaa_jax.analysis.results import CellResult, write_csv

__all__ = ["Band", "auto_smoothing", "curve_values", "curve_bands", "curves_figure", "learning_curves",
           "apaa_vs_sac_t", "value_bias", "q_estimate", "performance_profiles", "profile_rows", "mechanism",
           "MECHANISM_METRICS", "band_rows", "table_markdown", "iqm_markdown", "pilot_markdown", "write_figures",
           "label", "color", "time_to_return_figure"]

# Brax's own learners, beside ours in experiments/time_to_return.py.
PEER_STYLE = {"brax_sac": ("Brax SAC", "#000000"), "brax_ppo": ("Brax PPO", "#8c564b")}
# The colours of registered algorithms that name none, in registration order (more of matplotlib's tab10 and tab20).
_FALLBACK_COLORS = ("#e377c2", "#bcbd22", "#aec7e8", "#ffbb78", "#98df8a", "#c5b0d5", "#c49c94", "#f7b6d2", "#dbdb8d",
                    "#9edae5")
_UNKNOWN_COLOR = "#7f7f7f"
_FEW_SEEDS = 5  # below this the table warns that the percentile bootstrap is unreliable
_FIELD_LABEL = {"eval_return": "evaluation return", "value_bias": "value bias: mean Q − discounted return-to-go",
                "value_bias_soft": "soft value bias: mean Q − soft discounted return-to-go",
                "buffer_q": "Q est: mean Q(s, a) over the buffer's pairs",
                "buffer_q_true": "Q true: mean discounted return from them"}
# APAA's update metrics the mechanism figure draws (docs/algorithm.md), with their axis labels.
MECHANISM_METRICS = {"gate": "Γ(s), batch mean", "larger_critic_weight": "weight on the larger critic",
                     "lam": "Λ(s), batch mean", "k": "k_t = 1 − β^t",
                     "critic_gap": "critic gap: mean Q2 − Q1", "q_above_min": "Q_Γ − min(Q1, Q2)"}


def label(algo: str) -> str:
    """The name figures give ``algo``: its registration's label, a peer's, else ``algo`` itself."""
    if algo in agents.ALGORITHMS:
        return agents.algorithm(algo).label
    return PEER_STYLE.get(algo, (algo, None))[0]


def color(algo: str) -> str:
    """The colour of ``algo`` in every figure: its registration's, or the next fallback colour for a
    registered algorithm that names none (by its place among those), a peer's, else grey."""
    if algo in agents.ALGORITHMS:
        spec = agents.algorithm(algo)
        if spec.color:
            return spec.color
        unnamed = [name for name in agents.ALGORITHMS if not agents.algorithm(name).color]
        return _FALLBACK_COLORS[unnamed.index(algo) % len(_FALLBACK_COLORS)]
    return PEER_STYLE.get(algo, (None, _UNKNOWN_COLOR))[1]


@dataclasses.dataclass(frozen=True)
class Band:
    """One algorithm's curve in one env: the mean over seeds and its interval at each evaluation."""

    env: str
    algo: str
    field: str
    env_steps: np.ndarray
    estimate: stats.Estimate  # arrays [evaluations]
    num_seeds: int
    level: float
    smooth: int  # evaluations in the trailing moving average of each seed's curve (1 = none)
    synthetic: bool


def curve_values(cell: CellResult, field: str) -> np.ndarray:
    """``cell``'s curves [S, E] of ``field``: one of its own (``eval_return``, ``value_bias``, ...), or of
    its buffer-state bias (``CellResult.buffer_bias``; NaN where not measured) ``buffer_q``, the mean of
    its Q(s, a) over the pairs, or ``buffer_q_true``, the mean discounted return of the rollouts from
    them that follow a sample of the policy where the learner has one (the policy whose value its
    target estimates), else the policy mean (DDPG, TD3)."""
    if not field.startswith("buffer_"):
        return getattr(cell, field)
    missing = np.full(np.shape(cell.eval_return), np.nan)
    if field == "buffer_q":
        return cell.buffer_bias.get("q", missing)
    sampled = cell.buffer_bias.get("return_sampled")
    return sampled if sampled is not None and np.isfinite(sampled).any() else cell.buffer_bias.get("return", missing)


def auto_smoothing(cells: Iterable[CellResult], points: int = 100) -> int:
    """A moving-average window that leaves about ``points`` independent points per curve (1 for short curves)."""
    return max(1, round(max(len(c.env_steps) for c in cells) / points))


def curve_bands(cells: Iterable[CellResult], field: str = "eval_return", *, algos: Sequence[str] | None = None,
                smooth: int | None = None, level: float = 0.95, n_boot: int = 2_000, seed: int = 0) -> list[Band]:
    """The mean and percentile-bootstrap interval over seeds of ``field`` (``eval_return``,
    ``value_bias``, ``value_bias_soft`` or a ``curve_values`` field of the buffer-state bias) at every
    evaluation of every cell (of ``algos`` if given), each
    seed's curve first smoothed by a trailing moving average over ``smooth`` evaluations (None:
    ``auto_smoothing``)."""
    cells = [c for c in cells if algos is None or c.algo in algos]
    smooth = auto_smoothing(cells) if smooth is None and cells else (smooth or 1)
    bands = []
    for c in cells:
        curves = stats.moving_average(curve_values(c, field), smooth)
        est = stats.bootstrap_ci(curves, level=level, n_boot=n_boot, rng=stats.make_rng(seed, c.env, c.algo, field))
        bands.append(Band(env=c.env, algo=c.algo, field=field, env_steps=np.asarray(c.env_steps), estimate=est,
                          num_seeds=c.num_seeds, level=level, smooth=smooth, synthetic=c.synthetic))
    return bands


def band_rows(bands: Iterable[Band]) -> list[dict[str, Any]]:
    """The plotted numbers as tidy rows: env, algo, field, env_steps, seeds present, smoothing window,
    mean, low, high."""
    return [dict(env=b.env, algo=b.algo, field=b.field, env_steps=int(s), seeds=int(b.estimate.n[i]),
                 smooth=b.smooth, mean=b.estimate.mean[i], low=b.estimate.low[i], high=b.estimate.high[i])
            for b in bands for i, s in enumerate(b.env_steps)]


# --------------------------------------------------------------------------- figures


def _new_figure(panels: int):
    from matplotlib.figure import Figure  # lazily: the core package does not need matplotlib

    cols = min(panels, 3)
    rows = math.ceil(panels / cols)
    fig = Figure(figsize=(max(6.0, 4.8 * cols), 3.7 * rows + 0.7), layout="constrained")
    axes = fig.subplots(rows, cols, squeeze=False).ravel()
    for ax in axes[panels:]:
        ax.set_visible(False)
    return fig, axes[:panels]


def _spread(ys: Sequence[float], gap: float) -> list[float]:
    """``ys`` moved apart (in their order) so that neighbours are at least ``gap`` apart, centred on the originals."""
    order = np.argsort(ys)
    placed = np.asarray(ys, dtype=float)[order].copy()
    for i in range(1, len(placed)):
        placed[i] = max(placed[i], placed[i - 1] + gap)
    placed -= (placed - np.asarray(ys, dtype=float)[order]).mean()
    out = np.empty_like(placed)
    out[order] = placed
    return out.tolist()


def _direct_labels(ax, ends: list[tuple[str, float, float]], texts: Sequence[str] | None = None) -> None:
    """Each line's name (or ``texts``) at its right end, in its colour, pulled apart where they would overlap."""
    if not ends:
        return
    low, high = ax.get_ylim()
    ys = _spread([y for _, _, y in ends], 0.07 * (high - low))
    x_max = max(x for _, x, _ in ends)
    texts = texts or [label(algo) for algo, _, _ in ends]
    for (algo, _, _), y, text in zip(ends, ys, texts):
        ax.annotate(text, xy=(x_max, y), xytext=(4, 0), textcoords="offset points", va="center",
                    ha="left", color=color(algo), fontsize=9, fontweight="bold", annotation_clip=False)


def _seeds_text(bands: Sequence[Band]) -> str:
    counts = sorted({b.num_seeds for b in bands})
    return f"{counts[0]} seeds" if len(counts) == 1 else f"{counts[0]}–{counts[-1]} seeds"


def _panel(ax, env: str, bands: Sequence[Band], *, zero_line: bool, dashed: Collection[str] = ()) -> None:
    from matplotlib.ticker import EngFormatter

    ends = []
    for b in bands:
        est = b.estimate
        ok = np.isfinite(est.mean)
        if not ok.any():
            continue
        x = b.env_steps[ok]
        ax.fill_between(x, est.low[ok], est.high[ok], color=color(b.algo), alpha=0.18, linewidth=0)
        ax.plot(x, est.mean[ok], color=color(b.algo), linewidth=1.6 if b.algo == "apaa" else 1.1,
                linestyle="--" if b.field in dashed else "-", label=label(b.algo))
        if b.field not in dashed:  # a dashed line is named by its solid one's label
            ends.append((b.algo, float(x[-1]), float(est.mean[ok][-1])))
    steps = max(int(b.env_steps[-1]) for b in bands)
    ax.set_title(f"{env} — {_seeds_text(bands)}, {steps:,} env steps", fontsize=10)
    ax.xaxis.set_major_formatter(EngFormatter(sep=""))
    ax.set_xlabel("env steps per seed")
    ax.grid(alpha=0.3, linewidth=0.5)
    if zero_line:
        ax.axhline(0.0, color="black", linewidth=0.9, linestyle="--")
        ax.text(0.01, 0.98, "↑ over-estimates", transform=ax.transAxes, va="top", fontsize=8, color="0.35")
        ax.text(0.01, 0.02, "↓ under-estimates", transform=ax.transAxes, va="bottom", fontsize=8, color="0.35")
    if not any(np.isfinite(b.estimate.mean).any() for b in bands):
        ax.set_xlim(0, steps)
        ax.set_ylim(-1, 1)
        why = ("no evaluation step qualified\n(γ^h < 0.01 needs a terminated episode or\na long enough rest "
               "of the episode)") if bands[0].field == "value_bias" else "every value is missing"
        ax.text(0.5, 0.7, f"no values: {why}", transform=ax.transAxes, ha="center", va="center", fontsize=8,
                color="0.35")
    else:
        ax.margins(x=0.02)
    _direct_labels(ax, ends)


def _title(figure: str, bands: Sequence[Band]) -> str:
    if not bands:
        return figure
    b = bands[0]
    smoothed = f", each seed's curve a trailing mean over {b.smooth} evaluations" if b.smooth > 1 else ""
    synthetic = ("\nSYNTHETIC DATA, made up for a demonstration: not results"
                 if any(x.synthetic for x in bands) else "")
    return f"{figure}\n(mean over seeds, {b.level:.0%} bootstrap confidence band{smoothed}){synthetic}"


def curves_figure(bands: Sequence[Band], *, figure: str, ylabel: str, zero_line: bool = False,
                  dashed: Collection[str] = ()):
    """One panel per env (in the bands' order), a mean line and band per algorithm and field (the
    fields in ``dashed`` dashed, unlabelled); a Figure (with a single note in place of panels where
    there are no bands). ``figure`` heads the title."""
    if not bands:
        fig, (ax,) = _new_figure(1)
        ax.set_axis_off()
        ax.text(0.5, 0.5, "nothing to plot: these results hold no runs of the algorithms asked for",
                transform=ax.transAxes, ha="center", va="center", fontsize=10, color="0.35")
        fig.suptitle(figure, fontsize=11)
        return fig
    envs = list(dict.fromkeys(b.env for b in bands))
    fig, axes = _new_figure(len(envs))
    for ax, env in zip(axes, envs):
        _panel(ax, env, [b for b in bands if b.env == env], zero_line=zero_line, dashed=dashed)
    for ax in axes[:: min(len(envs), 3)]:
        ax.set_ylabel(ylabel)
    fig.suptitle(_title(figure, bands), fontsize=11)
    return fig


def learning_curves(cells: Iterable[CellResult], *, algos: Sequence[str] | None = None,
                    bands: Sequence[Band] | None = None, **band_options):
    """Fig. 2: evaluation return against env steps, every algorithm (or ``algos``), one panel per env.
    ``band_options`` go to ``curve_bands``; ``bands`` (from it) skips recomputing them."""
    bands = bands if bands is not None else curve_bands(cells, "eval_return", algos=algos, **band_options)
    return curves_figure(bands, figure="Fig. 2: evaluation return against env steps",
                         ylabel=_FIELD_LABEL["eval_return"])


def apaa_vs_sac_t(cells: Iterable[CellResult], *, bands: Sequence[Band] | None = None, **band_options):
    """Fig. 3: APAA against SAC-t (learned temperature), evaluation return against env steps."""
    pair = ("apaa", "sac_t")
    bands = ([b for b in bands if b.algo in pair] if bands is not None
             else curve_bands(cells, "eval_return", algos=pair, **band_options))
    return curves_figure(bands, figure="Fig. 3: APAA against SAC-t", ylabel=_FIELD_LABEL["eval_return"])


def value_bias(cells: Iterable[CellResult], *, algos: Sequence[str] | None = None,
               bands: Sequence[Band] | None = None, soft: bool = False, **band_options):
    """Fig. 5: value bias (mean Q − discounted return-to-go over the qualifying evaluation steps,
    docs/algorithm.md#value-bias) over training per algorithm, zero marked: above it the critic over-estimates.
    ``soft``: against the soft return-to-go, each algorithm's own entropy term added (equal to the hard
    one for DDPG and TD3), so that a soft Q is not read as over-estimating by its entropy bonus."""
    field = "value_bias_soft" if soft else "value_bias"
    bands = bands if bands is not None else curve_bands(cells, field, algos=algos, **band_options)
    figure = ("Fig. 5b: value estimate against the soft discounted return (each algorithm's entropy term)" if soft
              else "Fig. 5: value estimate against true discounted return")
    return curves_figure(bands, figure=figure, ylabel=_FIELD_LABEL[field], zero_line=True)


def q_estimate(cells: Iterable[CellResult], *, algos: Sequence[str] | None = None,
               bands: Sequence[Band] | None = None, **band_options):
    """Fig. 5 in the paper's form (its Appendix G): per env, each algorithm's Q estimate (solid, "Q est":
    the mean of its Q(s, a) over the (state, action) pairs of its buffer-state bias) and the true Q
    (dashed, "Q true": the mean discounted return of rollouts from them under the current policy, a
    sample of it where the learner's policy is stochastic, its mean for DDPG and TD3; ``curve_values``)
    over env steps (docs/algorithm.md#value-bias). ``bands``: of ``buffer_q`` and ``buffer_q_true``."""
    if bands is None:
        bands = [b for field in ("buffer_q", "buffer_q_true")
                 for b in curve_bands(cells, field, algos=algos, **band_options)]
    return curves_figure(bands, figure="Fig. 5: value estimate (Q est, solid) against true value (Q true, dashed) "
                                       "at (state, action) pairs of the replay buffer\nQ true: the discounted return "
                                       "following a sample of a stochastic policy, the mean of a deterministic one",
                         ylabel="Q(s, a) and the discounted return from (s, a)", dashed=("buffer_q_true",))


# --------------------------------------------------------------------------- performance profiles


_PROFILE_TAUS = np.linspace(0.0, 1.0, 101)
_METRIC_NAME = {"final": "final return", "auc": "AUC"}
_CLOCK_NAME = {"env_steps": "matched env steps", "wall_s": "matched wall-clock"}


def profile_rows(cells: Sequence[CellResult], *, k: int = 10, level: float = 0.95, n_boot: int = 2_000,
                 seed: int = 0, taus: Sequence[float] = _PROFILE_TAUS) -> list[dict[str, Any]]:
    """The performance profiles as tidy rows: per clock (matched env steps, matched wall-clock), metric
    (final return, AUC), algorithm and τ, the fraction of runs whose per-env min-max normalised score
    exceeds τ with its stratified bootstrap band (``stats.performance_profile``)."""
    rows = []
    for clock in stats.CLOCKS:
        for metric in _METRIC_NAME:
            for algo, strata in stats.profile_scores(cells, clock, metric, k=k).items():
                est = stats.performance_profile(*strata, taus=taus, level=level, n_boot=n_boot,
                                                rng=stats.make_rng(seed, algo, metric, clock, "profile"))
                rows += [dict(clock=clock, metric=metric, algo=algo, envs=len(strata), runs=int(est.n[i]), tau=float(t),
                              fraction=est.mean[i], low=est.low[i], high=est.high[i]) for i, t in enumerate(taus)]
    return rows


def performance_profiles(rows: Sequence[dict[str, Any]], *, level: float = 0.95):
    """Performance profiles from ``profile_rows``: one panel per (metric, clock), a line and band per
    algorithm; the fraction of runs (envs weighted equally) with normalised score above τ."""
    from matplotlib.figure import Figure

    panels = list(dict.fromkeys((r["metric"], r["clock"]) for r in rows))
    fig = Figure(figsize=(5.2 * max(1, min(len(panels), 2)), 4.0 * math.ceil(max(len(panels), 1) / 2) + 0.8),
                 layout="constrained")
    axes = fig.subplots(math.ceil(max(len(panels), 1) / 2), min(max(len(panels), 1), 2), squeeze=False).ravel()
    for ax in axes[len(panels):]:
        ax.set_visible(False)
    for ax, (metric, clock) in zip(axes, panels):
        mine = [r for r in rows if (r["metric"], r["clock"]) == (metric, clock)]
        for algo in dict.fromkeys(r["algo"] for r in mine):
            line = [r for r in mine if r["algo"] == algo]
            x = [r["tau"] for r in line]
            ax.fill_between(x, [r["low"] for r in line], [r["high"] for r in line], color=color(algo), alpha=0.18,
                            linewidth=0, step="post")
            ax.step(x, [r["fraction"] for r in line], where="post", color=color(algo), label=label(algo),
                    linewidth=1.6 if algo == "apaa" else 1.1)
        envs = max(r["envs"] for r in mine)
        ax.set_title(f"{_METRIC_NAME[metric]}, {_CLOCK_NAME[clock]} ({envs} envs)", fontsize=10)
        ax.set_xlabel("normalised score τ (per env: worst run 0, best run 1)")
        ax.set_ylabel("fraction of runs with score > τ")
        ax.set_xlim(0, 1)
        ax.set_ylim(-0.02, 1.02)
        ax.grid(alpha=0.3, linewidth=0.5)
        ax.legend(fontsize=8, loc="lower left")
    if not panels:
        axes[0].set_axis_off()
        axes[0].text(0.5, 0.5, "nothing to plot: no env has runs that differ", transform=axes[0].transAxes,
                     ha="center", va="center", fontsize=10, color="0.35")
    fig.suptitle(f"Performance profiles ({level:.0%} stratified bootstrap bands)", fontsize=11)
    return fig


# --------------------------------------------------------------------------- the mechanism


def mechanism(cells: Iterable[CellResult], *, algo: str = "apaa", metrics: Sequence[str] = tuple(MECHANISM_METRICS),
              smooth: int = 1):
    """APAA's mechanism over training: one row of panels per env, one panel per update metric of
    ``metrics`` (Γ, its weight on the larger critic, Λ, k_t, the critic gap Q2 − Q1, the lift of Q_Γ above
    min(Q1, Q2); epoch means of
    the update's batch means) and the hard and soft value bias, one thin line per seed and the mean
    over seeds in bold. Eq. 14 moves Γ toward the larger critic: a positive gap with Γ above ½ (or a
    negative one with Γ below) lifts Q_Γ above the clipped double-Q, which the value bias then shows."""
    from matplotlib.figure import Figure
    from matplotlib.ticker import EngFormatter

    cells = [c for c in cells if c.algo == algo and any(m in c.metrics for m in metrics)]
    columns = [*metrics, "value_bias", "value_bias_soft"]
    fig = Figure(figsize=(2.9 * len(columns), 2.6 * max(1, len(cells)) + 0.8), layout="constrained")
    axes = fig.subplots(max(1, len(cells)), len(columns), squeeze=False)
    if not cells:
        for ax in axes.ravel():
            ax.set_axis_off()
        axes[0, 0].text(0.0, 0.5, f"nothing to plot: no {label(algo)} cell holds its update metrics",
                        transform=axes[0, 0].transAxes, fontsize=10, color="0.35")
    for row, c in zip(axes, cells):
        for ax, name in zip(row, columns):
            values = getattr(c, name) if name.startswith("value_bias") else c.metrics.get(name)
            if values is None or not np.isfinite(values).any():
                ax.text(0.5, 0.5, "not logged", transform=ax.transAxes, ha="center", va="center", color="0.35")
                ax.set_xlim(0, int(c.env_steps[-1]))
            else:
                values = stats.moving_average(values, smooth)
                for seed_curve in values:
                    ax.plot(c.env_steps, seed_curve, color=color(algo), linewidth=0.6, alpha=0.35)
                with np.errstate(all="ignore"):
                    ax.plot(c.env_steps, stats._nanmean(values), color="black", linewidth=1.4)
            if name in ("critic_gap", "q_above_min", "value_bias", "value_bias_soft"):
                ax.axhline(0.0, color="0.5", linewidth=0.8, linestyle="--")
            if name in ("gate", "larger_critic_weight"):
                ax.axhline(0.5, color="0.5", linewidth=0.8, linestyle=":")
            ax.set_title(f"{c.env}: {MECHANISM_METRICS.get(name) or _FIELD_LABEL[name].split(':')[0]}", fontsize=9)
            ax.xaxis.set_major_formatter(EngFormatter(sep=""))
            ax.grid(alpha=0.3, linewidth=0.5)
        row[0].set_ylabel(f"{c.num_seeds} seeds")
    for ax in axes[-1]:
        ax.set_xlabel("env steps per seed")
    synthetic = "\nSYNTHETIC DATA, made up for a demonstration: not results" if any(c.synthetic for c in cells) else ""
    fig.suptitle(f"The mechanism: {label(algo)}'s switches, critic gap and value bias per seed (thin) and their "
                 f"mean (black){synthetic}", fontsize=11)
    return fig


# --------------------------------------------------------------------------- the table


def _interval(mean: float | None, low: float | None, high: float | None, *, signed: bool = False) -> str:
    if mean is None or not math.isfinite(mean):
        return "–"
    fmt = "{:+,.0f}" if signed else "{:,.0f}"
    return f"{fmt.format(mean)} [{low:,.0f}, {high:,.0f}]"


def table_markdown(rows: Sequence[dict[str, Any]], *, level: float = 0.95, k: int = 10) -> str:
    """``stats.summary_table`` rows as a Markdown table; a difference whose interval excludes 0 is bold."""
    reference = next((r["reference"] for r in rows if r.get("reference")), "apaa")
    ref = label(reference)
    head = (f"| env | algorithm | seeds | steps | final return | AUC (mean return) | "
            f"{ref} − it, final | {ref} − it, AUC |")
    lines = [head, "|" + "---|" * 8]
    ends: dict[str, set[int]] = {}
    for r in rows:
        ends.setdefault(r["env"], set()).add(r["env_steps"])
    for r in rows:
        cells = [r["env"], label(r["algo"]), str(r["seeds"]), f"{r['env_steps']:,}",
                 _interval(r["final"], r["final_low"], r["final_high"]),
                 _interval(r["auc"], r["auc_low"], r["auc_high"])]
        for metric in ("final", "auc"):
            text = _interval(r[f"{metric}_diff"], r[f"{metric}_diff_low"], r[f"{metric}_diff_high"], signed=True)
            p = r[f"{metric}_p_welch"]
            if r[f"{metric}_diff"] is not None:
                text += f" p={p:.3g}" if p is not None and math.isfinite(p) else ""
                text = f"**{text}**" if r[f"{metric}_significant"] else text
                if len(ends[r["env"]]) > 1:  # unequal budgets in this env: say which one it compares at
                    text += f" (at {r['compared_at']:,})"
            cells.append(text)
        lines.append("| " + " | ".join(cells) + " |")
    note = (f"\nMeans over seeds with {level:.0%} percentile-bootstrap intervals; final = mean of the last "
            f"{k} evaluations, or of the last tenth of them if that is fewer (at least the last one); AUC = trapezoid area under the return curve / its span of env "
            f"steps. Bold: the interval of {ref}'s difference excludes 0. p: Welch's t-test, two-sided, not "
            f"corrected for multiple comparisons.")
    uneven = [env for env, steps in ends.items() if len(steps) > 1]
    if uneven:
        note += (f" Runs in {', '.join(uneven)} end at different env steps (unfinished cells): a difference "
                 f"there compares the two runs at the shorter one's budget, named in brackets, from their "
                 f"evaluations up to it.")
    if rows and min(r["seeds"] for r in rows) < _FEW_SEEDS:
        note += (f" With fewer than {_FEW_SEEDS} seeds the bootstrap intervals are far too narrow (few distinct "
                 f"resamples): read the p-values.")
    return "\n".join(lines) + "\n" + note + "\n"


def _p_text(p: float | None) -> str:
    return "" if p is None or not math.isfinite(p) else (f"p={p:.2g}" if p >= 1e-4 else "p<0.0001")


def iqm_markdown(tables: dict[str, Sequence[dict[str, Any]]], *, level: float = 0.95, k: int = 10) -> str:
    """``stats.iqm_table`` rows, one table per clock (``{clock: rows}``), as Markdown; a difference whose
    Holm-adjusted p is below 1 − level is bold."""
    out = []
    for clock, rows in tables.items():
        reference = next((r["reference"] for r in rows if r.get("reference")), "apaa")
        ref = label(reference)
        unit = "env steps" if clock == "env_steps" else "s"
        out += [f"### At {_CLOCK_NAME[clock]}", "",
                f"| env | algorithm | seeds | budget ({unit}) | evals | final return, IQM | AUC, IQM | "
                f"{ref} − it, final | {ref} − it, AUC |", "|" + "---|" * 9]
        for r in rows:
            cells = [r["env"], label(r["algo"]), str(r["seeds"]), f"{r['budget']:,.0f}", str(r["evaluations"]),
                     _interval(r["final_iqm"], r["final_low"], r["final_high"]),
                     _interval(r["auc_iqm"], r["auc_low"], r["auc_high"])]
            for metric in ("final", "auc"):
                text = _interval(r[f"{metric}_diff"], r[f"{metric}_diff_low"], r[f"{metric}_diff_high"], signed=True)
                if r[f"{metric}_diff"] is not None:
                    text += f" {_p_text(r[f'{metric}_p_holm'])}"
                    text = f"**{text}**" if r[f"{metric}_significant"] else text
                cells.append(text)
            out.append("| " + " | ".join(cells) + " |")
        out.append("")
    out.append(
        f"IQM: the interquartile mean over seeds (the mean of the middle half: of 10 seeds, the middle 6), with its "
        f"{level:.0%} stratified percentile-bootstrap interval (Agarwal et al. 2021). Every cell of an env is cut at "
        f"that env's matched budget, the shortest run's last env step or wall-clock second; final = mean of the last "
        f"{k} evaluations within it, or of the last tenth of them if fewer (at least the last one); AUC = trapezoid "
        f"area under the return curve over the budget's clock / its span. Differences: IQM of {ref} − IQM of the "
        f"algorithm with a bootstrap interval; p: two-sided permutation test of that difference (exact over every "
        f"split of the seeds up to 200,000 splits), Holm-adjusted over the env's baselines, per metric. Bold: "
        f"adjusted p < {1 - level:.2g}.")
    return "\n".join(out) + "\n"


def pilot_markdown(pilot: dict[str, Any]) -> str:
    """A pilot's ``pilot.json`` (``apaa_jax.analysis.answer``) as Markdown: one row per (regime, algorithm) with the
    IQM over seeds of each seed's return at its last evaluation within the budget, their range, the env
    steps per seed reached, the evaluations inside the budget and the first one's time from launch; then
    the winner (the regime of the highest reference IQM)."""
    budget, reference = pilot["budget_s"], label(pilot["reference"])
    out = [f"| regime | algorithm | seeds | IQM at {budget:g} s | seeds' range | env steps per seed | evaluations | "
           f"first evaluation |", "|" + "---|" * 8]
    for r in pilot["rows"]:
        iqm = "–" if r["iqm"] is None else f"{r['iqm']:,.0f}"
        spread = "–" if r["min"] is None else f"{r['min']:,.0f} to {r['max']:,.0f}"
        first = "–" if r["first_evaluation_s"] is None else f"{r['first_evaluation_s']:,.0f} s"
        regime = f"**{r['regime']}**" if r["regime"] == pilot["winner"] else r["regime"]
        out.append(f"| {regime} | {label(r['algo'])} | {r['seeds']} | {iqm} | {spread} | {r['env_steps']:,} | "
                   f"{r['evaluations']} | {first} |")
    out += ["", f"{pilot['task']}: each regime one program of {', '.join(label(a) for a in pilot['algos'])} "
                f"({pilot['seeds']} seeds each), a fresh process given {budget:g} s from its launch (compiles "
                f"included); each seed scores its last evaluation at or before {budget:g} s. {pilot['device']}, "
                f"{pilot['date']}. The regime of the highest {reference} IQM, **{pilot['winner']}**, is the task's "
                f"default."]
    return "\n".join(out) + "\n"


def protocol_markdown(table: dict[str, Any]) -> str:
    """``stats.protocol_table`` as Markdown: one row per protocol, then how far each protocol's difference
    is from the first's; a difference whose p (or whose gap's interval) excludes 0 at the level is bold."""
    ref, base, level = label(table["reference"]), label(table["baseline"]), table["level"]
    out = [f"| protocol | env steps per seed | evals | seeds | {ref}, IQM | {base}, IQM | {ref} − {base} |",
           "|" + "---|" * 7]
    for r in table["rows"]:
        d = r["diff"]
        text = f"{_interval(d['diff'], d['low'], d['high'], signed=True)} {_p_text(d['p'])}"
        text = f"**{text}**" if d["p"] < 1 - level else text
        out.append(f"| {r['protocol']} | {r['last_evaluation']:,.0f} | {r['evaluations']} | {r['seeds']} | "
                   + " | ".join(_interval(r[a]["iqm"], r[a]["low"], r[a]["high"])
                                for a in (table["reference"], table["baseline"])) + f" | {text} |")
    out.append("")
    for g in table["gaps"]:
        text = _interval(g["diff"], g["low"], g["high"], signed=True)
        text = f"**{text}**" if g["low"] > 0 or g["high"] < 0 else text
        out.append(f"{ref} − {base} under {g['protocol']} minus the same under {g['against']}: {text}.")
    out += ["", f"{table['env']}, each cell cut at {table['budget']:,.0f} env steps per seed. Final return (the mean of "
            f"the last {table['k']} evaluations within the cut, or of the last tenth of them if fewer, at least the last "
            f"one) as the IQM over seeds with its {level:.0%} stratified bootstrap interval; {ref} − {base}: the IQM "
            f"difference, its bootstrap interval and its two-sided permutation p (one test per protocol); the gap "
            f"between protocols: the difference of the two IQM differences, its interval from resampling each of the "
            f"four groups on its own. Bold: p (or the interval) excludes 0 at {1 - level:.2g}."]
    return "\n".join(out) + "\n"


# --------------------------------------------------------------------------- everything at once


def write_figures(cells: Sequence[CellResult], out_dir: Path | str, *, k: int = 10, level: float = 0.95,
                  n_boot: int = 10_000, band_boot: int = 2_000, smooth: int | None = None, seed: int = 0,
                  dpi: int = 130) -> list[Path]:
    """Figs. 2, 3 and 5 as PNG with the plotted numbers as CSV, and the table as CSV and Markdown,
    into ``out_dir``; returns the paths written. Fig. 3 is left out where no env has both APAA and
    SAC-t. ``smooth`` is the curves' moving-average window (None: ``auto_smoothing``); the tables
    use the raw evaluations. Besides: ``fig5_value_bias_soft`` where some cell holds the soft bias,
    ``fig5_q_estimate`` (Fig. 5 in the paper's form, ``q_estimate``) where some cell holds the buffer-state bias,
    ``fig_profiles`` (performance profiles; bands of ``band_boot`` resamples) where some env has runs
    that differ, ``fig_mechanism`` where an APAA cell holds its update metrics, and ``table_iqm``
    (``stats.iqm_table`` at matched env steps and at matched wall-clock) as CSV and Markdown."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    options = dict(smooth=smooth, level=level, n_boot=band_boot, seed=seed)
    returns = curve_bands(cells, "eval_return", **options)
    biases = curve_bands(cells, "value_bias", **options)
    figures = [("fig2_learning_curves", learning_curves(cells, bands=returns), returns),
               ("fig5_value_bias", value_bias(cells, bands=biases), biases)]
    pair = [b for b in returns if b.algo in ("apaa", "sac_t")]
    if any({"apaa", "sac_t"} <= {b.algo for b in pair if b.env == env} for env in {b.env for b in pair}):
        figures.insert(1, ("fig3_apaa_vs_sac_t", apaa_vs_sac_t(cells, bands=pair), pair))
    written = []
    if any(np.isfinite(c.value_bias_soft).any() for c in cells):
        soft = curve_bands(cells, "value_bias_soft", **options)
        figures.append(("fig5_value_bias_soft", value_bias(cells, bands=soft, soft=True), soft))
    if any(np.isfinite(curve_values(c, "buffer_q")).any() for c in cells):
        estimates = [b for field in ("buffer_q", "buffer_q_true") for b in curve_bands(cells, field, **options)]
        figures.append(("fig5_q_estimate", q_estimate(cells, bands=estimates), estimates))
    for name, fig, bands in figures:
        fig.savefig(out / f"{name}.png", dpi=dpi)
        written += [out / f"{name}.png", write_csv(out / f"{name}.csv", band_rows(bands))]
    rows = stats.summary_table(cells, k=k, level=level, n_boot=n_boot, seed=seed)
    written.append(write_csv(out / "table_returns.csv", rows))
    (out / "table_returns.md").write_text(table_markdown(rows, level=level, k=k))
    written.append(out / "table_returns.md")
    tables = {clock: stats.iqm_table(cells, clock=clock, k=k, level=level, n_boot=n_boot, seed=seed)
              for clock in stats.CLOCKS}
    written.append(write_csv(out / "table_iqm.csv", [row for clock_rows in tables.values() for row in clock_rows]))
    (out / "table_iqm.md").write_text(iqm_markdown(tables, level=level, k=k))
    written.append(out / "table_iqm.md")
    profiles = profile_rows(cells, k=k, level=level, n_boot=band_boot, seed=seed)
    if profiles:
        performance_profiles(profiles, level=level).savefig(out / "fig_profiles.png", dpi=dpi)
        written += [out / "fig_profiles.png", write_csv(out / "fig_profiles.csv", profiles)]
    if any(c.algo == "apaa" and any(m in c.metrics for m in MECHANISM_METRICS) for c in cells):
        mechanism(cells, smooth=options["smooth"] or auto_smoothing(cells)).savefig(out / "fig_mechanism.png", dpi=dpi)
        written.append(out / "fig_mechanism.png")
    return written


def time_to_return_figure(results: Sequence[dict[str, Any]], thresholds: Sequence[float] = ()):
    """Evaluation return against wall-clock seconds from launch (imports and compiles included),
    one panel per env and one line per run, from ``experiments/time_to_return.py``'s ``results``
    (each ``env``, ``run`` and ``points`` of ``wall_s`` / ``eval_return``); ``thresholds`` dotted.
    A run with a ``variant`` (its call's ``--set``) is dashed, in its run's colour, the variant in its
    label. Each evaluation's return holds until the next one (steps, not lines: between two evaluations
    the return is unknown, and the last one measured is what a run stopped then is known to have)."""
    envs = list(dict.fromkeys(r["env"] for r in results))
    fig, axes = _new_figure(len(envs))
    for ax, env in zip(axes, envs):
        ends, texts = [], []
        for r in (r for r in results if r["env"] == env):
            points = [p for p in r["points"] if math.isfinite(p["eval_return"])]
            if not points:
                continue
            x, y = [p["wall_s"] for p in points], [p["eval_return"] for p in points]
            variant = r.get("variant", "")
            ax.plot(x, y, marker="o", markersize=3, color=color(r["run"]), lw=1.8 if r["run"] == "apaa" else 1.3,
                    ls="--" if variant else "-", drawstyle="steps-post")
            ends.append((r["run"], x[-1], y[-1]))
            texts.append(f"{label(r['run'])} ({variant})" if variant else label(r["run"]))
        for t in thresholds:
            ax.axhline(t, color="0.6", lw=0.8, ls=":")
        _direct_labels(ax, ends, texts)
        ax.set_title(env)
        ax.set_xlabel("wall-clock from launch, s (compiles included)")
        ax.set_ylabel("evaluation return")
        ax.set_xlim(left=0)
    return fig
