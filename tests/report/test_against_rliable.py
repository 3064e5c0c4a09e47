"""trackshift/report/intervals.py against rliable (Agarwal et al. 2021), the library whose
definitions it follows: the same IQM and probability of improvement to the last bit on the same
scores, and percentile intervals that agree with rliable's stratified bootstrap up to Monte Carlo
error (the two draw different resamples; both are seeded, so the comparison is repeatable)."""

from __future__ import annotations

import warnings

import numpy as np
import pytest

from trackshift.report.intervals import bootstrap, iqm, probability_of_improvement

rliable_metrics = pytest.importorskip("rliable.metrics")
rliable_library = pytest.importorskip("rliable.library")

RNG = np.random.default_rng(7)
X = RNG.normal(0.3, 0.08, size=(10, 3))
Y = RNG.normal(0.25, 0.08, size=(10, 3))


def test_iqm_and_probability_of_improvement_equal_rliable_s() -> None:
    assert iqm(X) == rliable_metrics.aggregate_iqm(X)
    assert iqm(X[:, 0]) == rliable_metrics.aggregate_iqm(X[:, :1])
    assert probability_of_improvement(X, Y) == rliable_metrics.probability_of_improvement(X, Y)


def _rliable_interval(scores: dict[str, object], func: object, reps: int) -> np.ndarray:
    with warnings.catch_warnings():  # arch's notice that RandomState is deprecated
        warnings.simplefilter("ignore", FutureWarning)
        _, ci = rliable_library.get_interval_estimates(
            scores, func, reps=reps, random_state=np.random.RandomState(0)
        )
    return np.asarray(next(iter(ci.values())))[:, 0]


def test_the_iqm_interval_agrees_with_rliable_s() -> None:
    ours = bootstrap(iqm, X, reps=5_000, seed=0)
    low, high = _rliable_interval(
        {"x": X}, lambda s: np.array([rliable_metrics.aggregate_iqm(s)]), 5_000
    )
    width = high - low
    assert width > 0.02  # ten runs of sd 0.08: a real interval, not a point
    assert abs(ours.low - low) < 0.1 * width and abs(ours.high - high) < 0.1 * width


def test_the_improvement_interval_agrees_with_rliable_s() -> None:
    ours = bootstrap(probability_of_improvement, X, Y, reps=1_000, seed=0)
    low, high = _rliable_interval(
        {"p": [X, Y]},
        lambda a, b: np.array([rliable_metrics.probability_of_improvement(a, b)]),
        1_000,
    )
    width = high - low
    assert abs(ours.low - low) < 0.1 * width and abs(ours.high - high) < 0.1 * width
