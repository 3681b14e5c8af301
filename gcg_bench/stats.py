"""Aggregate statistics for few-seed RL comparisons, following rliable (Agarwal et al., 2021).

numpy + scipy only. Scores come as one array per task (env), each holding one score per run
(seed). Confidence intervals use the stratified percentile bootstrap: each task's runs are
resampled with replacement independently, so a resample never moves runs between tasks.

Degenerate input: every task needs at least 2 scores (otherwise ``ValueError``, naming the task
and its size). When every bootstrap resample gives the same value -- e.g. all scores are equal,
or each task is constant -- the interval is ``(x, x)`` with ``x`` the point estimate, with no
warning and no NaN.
"""

from __future__ import annotations

import inspect
import warnings
from collections.abc import Callable, Sequence

import numpy as np
from numpy.typing import ArrayLike
from scipy import stats

__all__ = [
    "bootstrap_ci",
    "iqm",
    "probability_of_improvement",
    "probability_of_improvement_ci",
]

# scipy >= 1.15 takes `rng`; older releases only `random_state`.
_RNG_KW = "rng" if "rng" in inspect.signature(stats.bootstrap).parameters else "random_state"


def iqm(x: ArrayLike, axis: int | None = None) -> float | np.ndarray:
    """Interquartile mean: the mean of the middle 50% of the scores (25% cut from each end).

    Returns a float for ``axis=None`` (all scores flattened, rliable's definition) and an array
    reduced along ``axis`` otherwise (as the vectorised bootstrap needs).
    """
    result = stats.trim_mean(np.asarray(x, dtype=float), 0.25, axis=axis)
    return float(result) if axis is None else result


def _as_tasks(scores_per_task: Sequence[ArrayLike]) -> list[np.ndarray]:
    """Per-task float arrays, checked to be finite and to hold at least 2 scores each."""
    tasks = [np.asarray(t, dtype=float).ravel() for t in scores_per_task]
    if not tasks:
        raise ValueError("no tasks: pass one array of scores per task")
    for i, t in enumerate(tasks):
        if t.size < 2:
            raise ValueError(
                f"task {i} has {t.size} score(s); the bootstrap needs at least 2 per task "
                f"(pass a list with one array per task, e.g. [scores] for a single task)"
            )
        if not np.all(np.isfinite(t)):
            raise ValueError(f"task {i} has non-finite scores: {t.tolist()}")
    return tasks


def _stratified_ci(
    samples: list[np.ndarray],
    statistic: Callable[..., float | np.ndarray],
    confidence: float,
    n_resamples: int,
    seed: int,
) -> tuple[float, float]:
    """Percentile bootstrap CI of ``statistic(*samples, axis=-1)``, each sample resampled alone."""
    estimate = float(statistic(*samples, axis=-1))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", stats.DegenerateDataWarning)
        res = stats.bootstrap(
            samples,
            statistic,
            n_resamples=n_resamples,
            vectorized=True,
            paired=False,
            confidence_level=confidence,
            method="percentile",
            **{_RNG_KW: np.random.default_rng(seed)},
        )
    dist = res.bootstrap_distribution
    if np.ptp(dist) == 0:  # every resample gave the same value: the documented (x, x)
        return estimate, estimate
    low, high = float(res.confidence_interval.low), float(res.confidence_interval.high)
    if np.isnan(low) or np.isnan(high):
        raise ValueError(f"bootstrap produced a NaN interval for {len(samples)} samples")
    return low, high


def bootstrap_ci(
    scores_per_task: Sequence[ArrayLike],
    statistic: Callable[..., float | np.ndarray] = iqm,
    confidence: float = 0.95,
    n_resamples: int = 2000,
    seed: int = 0,
) -> tuple[float, float]:
    """Stratified percentile-bootstrap confidence interval of an aggregate score.

    Each task's scores are resampled with replacement independently; ``statistic`` is applied to
    the concatenation of the resampled tasks. ``statistic(x, axis=-1)`` must reduce along
    ``axis`` like a numpy reduction (``iqm``, ``np.mean`` and ``np.median`` do).

    Returns ``(low, high)``; ``(x, x)`` when every resample gives the same value ``x``. Raises
    ``ValueError`` if there are no tasks, a task has fewer than 2 scores or a non-finite score.
    """
    tasks = _as_tasks(scores_per_task)

    def pooled(*samples: np.ndarray, axis: int = -1) -> float | np.ndarray:
        return statistic(np.concatenate(samples, axis=axis), axis=axis)

    return _stratified_ci(tasks, pooled, confidence, n_resamples, seed)


def _win_rate(x: np.ndarray, y: np.ndarray, axis: int = -1) -> np.ndarray:
    """P(X > Y) + P(X = Y)/2 of the two samples along ``axis``: Mann–Whitney U / (n·m)."""
    with np.errstate(divide="ignore", invalid="ignore"), warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # the p-value of all-tied samples
        u = stats.mannwhitneyu(x, y, axis=axis, method="asymptotic").statistic
    return u / (x.shape[axis] * y.shape[axis])


def _mean_win_rate(*samples: np.ndarray, axis: int = -1) -> np.ndarray:
    """Average over tasks of the win rate; ``samples`` is ``x_1, y_1, x_2, y_2, ...``."""
    rates = [_win_rate(x, y, axis) for x, y in zip(samples[0::2], samples[1::2], strict=True)]
    return np.mean(rates, axis=0)


def _paired_tasks(
    x_per_task: Sequence[ArrayLike], y_per_task: Sequence[ArrayLike], min_size: int
) -> list[np.ndarray]:
    """``[x_1, y_1, x_2, y_2, ...]`` as float arrays; both lists must cover the same tasks."""
    if len(x_per_task) != len(y_per_task):
        raise ValueError(f"x has {len(x_per_task)} tasks but y has {len(y_per_task)}")
    samples = []
    for i, (x, y) in enumerate(zip(x_per_task, y_per_task, strict=True)):
        for name, s in (("x", x), ("y", y)):
            a = np.asarray(s, dtype=float).ravel()
            if a.size < min_size:
                raise ValueError(f"task {i}: {name} has {a.size} score(s), need >= {min_size}")
            if not np.all(np.isfinite(a)):
                raise ValueError(f"task {i}: {name} has non-finite scores: {a.tolist()}")
            samples.append(a)
    if not samples:
        raise ValueError("no tasks: pass one array of scores per task for x and for y")
    return samples


def probability_of_improvement(
    x_per_task: Sequence[ArrayLike], y_per_task: Sequence[ArrayLike]
) -> float:
    """rliable's probability of improvement P(X > Y), in [0, 1].

    Per task, the Mann–Whitney U statistic of x against y divided by ``n·m``: the fraction of
    (x run, y run) pairs where x scores higher, ties counting 1/2. Averaged over tasks.
    """
    return float(_mean_win_rate(*_paired_tasks(x_per_task, y_per_task, min_size=1)))


def probability_of_improvement_ci(
    x_per_task: Sequence[ArrayLike],
    y_per_task: Sequence[ArrayLike],
    confidence: float = 0.95,
    n_resamples: int = 2000,
    seed: int = 0,
) -> tuple[float, float]:
    """Stratified percentile-bootstrap CI of :func:`probability_of_improvement`.

    x and y are resampled independently within each task. Returns ``(low, high)``; ``(p, p)``
    when every resample gives the same value ``p``. Raises ``ValueError`` when a task's x or y
    has fewer than 2 scores.
    """
    samples = _paired_tasks(x_per_task, y_per_task, min_size=2)
    return _stratified_ci(samples, _mean_win_rate, confidence, n_resamples, seed)
