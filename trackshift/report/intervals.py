"""Scores over seeds as the field reports them (Agarwal et al. 2021, "Deep Reinforcement Learning
at the Edge of the Statistical Precipice", and its library rliable): the interquartile mean,
percentile intervals from a bootstrap stratified by task, and the probability of improvement.

Scores are arrays of shape (runs, tasks) (a 1-D array is one task). Definitions follow rliable's:
the IQM is the mean of the middle 50% of all scores (``scipy.stats.trim_mean`` with 0.25: an
``int(0.25 n)`` cut at each end of the sorted scores); the stratified bootstrap resamples the
runs of each task with replacement, independently per task, and the interval is the percentile
one; the probability that X improves on Y is, per task, P(X > Y) + P(X = Y) / 2 over all pairs
of their runs (the Mann-Whitney U statistic over the number of pairs), averaged over tasks.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

Scores = npt.NDArray[np.float64]
REPS = 2000
"""Bootstrap resamples (rliable's examples use 2,000 and more)."""


def as_scores(values: npt.ArrayLike) -> Scores:
    """``values`` as a (runs, tasks) float array.

    :raises ValueError: not 1-D or 2-D, no run, or a score that is not finite.
    """
    x = np.asarray(values, dtype=np.float64)
    if x.ndim == 1:
        x = x[:, None]
    if x.ndim != 2 or x.shape[0] == 0 or x.shape[1] == 0:
        raise ValueError(f"scores: expected (runs, tasks) with a run and a task, got {x.shape}")
    if not np.isfinite(x).all():
        raise ValueError("scores: every score must be finite")
    return x


def iqm(values: npt.ArrayLike) -> float:
    """The interquartile mean of all scores: the mean of what is left once ``int(0.25 n)`` scores
    are cut from each end of the sorted ``n``.

    :param values: scores, (runs,) or (runs, tasks).
    """
    flat = np.sort(as_scores(values).ravel())
    cut = int(0.25 * flat.size)
    return float(flat[cut : flat.size - cut].mean())


def probability_of_improvement(x: npt.ArrayLike, y: npt.ArrayLike) -> float:
    """P(X > Y) + P(X = Y) / 2 per task over every pair of a run of ``x`` and a run of ``y``,
    averaged over the tasks.

    :param x: scores of the method, (runs_x, tasks).
    :param y: scores of the one it is compared with, (runs_y, tasks), the same tasks.
    :raises ValueError: the tasks differ.
    """
    a, b = as_scores(x), as_scores(y)
    if a.shape[1] != b.shape[1]:
        raise ValueError(f"tasks: {a.shape[1]} against {b.shape[1]}")
    per_task = []
    for t in range(a.shape[1]):
        diff = a[:, t, None] - b[None, :, t]
        per_task.append(float((diff > 0).mean() + 0.5 * (diff == 0).mean()))
    return float(np.mean(per_task))


@dataclass(frozen=True)
class Interval:
    """A point estimate and its bootstrap percentile interval."""

    estimate: float
    low: float
    high: float
    runs: int
    """Runs per task behind the estimate (the smallest count where several samples are joined)."""

    def text(self, decimals: int = 3) -> str:
        """``0.123 [0.100, 0.140]``."""
        f = f"{{:.{decimals}f}}"
        return f"{f.format(self.estimate)} [{f.format(self.low)}, {f.format(self.high)}]"


def _resample(x: Scores, rng: np.random.Generator) -> Scores:
    """One stratified resample: each task's runs drawn with replacement, on their own."""
    runs, tasks = x.shape
    rows = rng.integers(0, runs, size=(runs, tasks))
    return np.take_along_axis(x, rows, axis=0)


def bootstrap(
    statistic: Callable[..., float],
    *samples: npt.ArrayLike,
    reps: int = REPS,
    confidence: float = 0.95,
    seed: int = 0,
) -> Interval:
    """``statistic(*samples)`` and its percentile interval from a bootstrap stratified by task,
    each sample resampled on its own (for a comparison, the two methods' runs).

    :param statistic: e.g. :func:`iqm`, or :func:`probability_of_improvement` of two samples.
    :param samples: scores, each (runs, tasks).
    :param reps: resamples.
    :param confidence: the interval's coverage, in (0, 1).
    :param seed: the resampling's seed (the interval is repeatable).
    :raises ValueError: ``reps`` < 1 or ``confidence`` outside (0, 1).
    """
    if reps < 1:
        raise ValueError(f"reps: at least 1, got {reps}")
    if not 0 < confidence < 1:
        raise ValueError(f"confidence: in (0, 1), got {confidence}")
    xs = [as_scores(s) for s in samples]
    rng = np.random.default_rng(seed)
    draws = np.array([statistic(*(_resample(x, rng) for x in xs)) for _ in range(reps)])
    tail = 100 * (1 - confidence) / 2
    low, high = np.percentile(draws, [tail, 100 - tail])
    return Interval(float(statistic(*xs)), float(low), float(high), min(x.shape[0] for x in xs))


def performance_profile(values: npt.ArrayLike, taus: npt.ArrayLike) -> Scores:
    """The fraction of all scores above each threshold in ``taus`` (a score distribution's
    survival function, what a performance profile draws).

    :param values: scores, (runs, tasks).
    :param taus: thresholds.
    """
    flat = as_scores(values).ravel()
    t = np.asarray(taus, dtype=np.float64)
    return np.asarray((flat[None, :] > t[:, None]).mean(axis=1), dtype=np.float64)


def profile_band(
    values: npt.ArrayLike,
    taus: npt.ArrayLike,
    reps: int = REPS,
    confidence: float = 0.95,
    seed: int = 0,
) -> tuple[Scores, Scores]:
    """A pointwise percentile band around :func:`performance_profile` from the same stratified
    bootstrap as :func:`bootstrap` (one set of resamples for every threshold).

    :param values: scores, (runs, tasks).
    :param taus: thresholds.
    :returns: (low, high), one value per threshold.
    """
    x = as_scores(values)
    rng = np.random.default_rng(seed)
    curves = np.array([performance_profile(_resample(x, rng), taus) for _ in range(reps)])
    tail = 100 * (1 - confidence) / 2
    low, high = np.percentile(curves, [tail, 100 - tail], axis=0)
    return np.asarray(low, np.float64), np.asarray(high, np.float64)
