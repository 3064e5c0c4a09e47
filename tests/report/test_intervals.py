"""Scores over seeds (trackshift/report/intervals.py) against hand-computed values and what a
stratified percentile bootstrap must do."""

from __future__ import annotations

import numpy as np
import pytest

from trackshift.report.intervals import (
    as_scores,
    bootstrap,
    iqm,
    performance_profile,
    probability_of_improvement,
)


def test_the_iqm_is_the_mean_of_the_middle_half() -> None:
    assert iqm([1, 2, 3, 4, 5, 6, 7, 8]) == 4.5  # 3, 4, 5, 6
    assert iqm([0, 0, 0, 100]) == 0.0  # one cut at each end: the outlier is gone
    assert iqm([1, 2, 3]) == 2.0  # int(0.75) = 0: nothing cut
    # Runs x tasks: every score of every task together.
    assert iqm([[1, 10], [2, 20], [3, 30], [4, 40]]) == pytest.approx((3 + 4 + 10 + 20) / 4)


def test_the_probability_of_improvement_counts_every_pair() -> None:
    # (1 > 0) + (1 > 2) + (2 > 0) + (2 = 2) / 2 over four pairs
    assert probability_of_improvement([1, 2], [0, 2]) == pytest.approx(2.5 / 4)
    assert probability_of_improvement([3, 3], [3, 3]) == 0.5
    assert probability_of_improvement([5, 6], [1, 2]) == 1.0
    assert probability_of_improvement([1, 2], [5, 6]) == 0.0
    # averaged over tasks: task 0 always better, task 1 always worse
    assert probability_of_improvement([[5, 0], [6, 1]], [[1, 5], [2, 6]]) == 0.5
    with pytest.raises(ValueError, match="tasks"):
        probability_of_improvement([[1, 2]], [[1, 2, 3]])


def test_the_bootstrap_is_seeded_and_brackets_its_estimate() -> None:
    scores = np.random.default_rng(3).normal(0.4, 0.05, size=10)
    a = bootstrap(iqm, scores, seed=11)
    assert a == bootstrap(iqm, scores, seed=11)
    assert a != bootstrap(iqm, scores, seed=12)
    assert a.low <= a.estimate <= a.high and a.runs == 10
    assert a.estimate == iqm(scores)


def test_the_percentile_interval_of_a_mean_has_the_textbook_width() -> None:
    rng = np.random.default_rng(5)
    scores = rng.normal(0.0, 1.0, size=40)
    mean = bootstrap(lambda x: float(x.mean()), scores, reps=4000, seed=1)
    sd = scores.std(ddof=1)
    textbook = 2 * 1.96 * sd / np.sqrt(scores.size)
    assert (mean.high - mean.low) == pytest.approx(textbook, rel=0.2)


def test_constant_scores_have_a_point_interval() -> None:
    interval = bootstrap(iqm, [0.25] * 6, reps=200)
    assert (interval.estimate, interval.low, interval.high) == (0.25, 0.25, 0.25)


def test_each_task_is_resampled_on_its_own() -> None:
    # Rows pair the tasks' runs; a resample stratified by task draws each task's runs on its own,
    # so the pairing is broken in most resamples (a resample of whole rows would keep it).
    paired = np.array([[0, 0], [1, 1], [2, 2], [3, 3]], dtype=float)

    def agreement(x: np.ndarray) -> float:
        return float((x[:, 0] == x[:, 1]).mean())

    interval = bootstrap(agreement, paired, reps=500, seed=2)
    assert interval.estimate == 1.0 and interval.low < 0.5


def test_a_comparison_resamples_both_methods() -> None:
    better = np.array([0.5, 0.52, 0.48, 0.51, 0.49])
    worse = np.array([0.3, 0.32, 0.28, 0.31, 0.29])
    clear = bootstrap(probability_of_improvement, better, worse, reps=300)
    assert (clear.estimate, clear.low, clear.high) == (1.0, 1.0, 1.0)
    mixed = bootstrap(probability_of_improvement, better, better - 0.005, reps=300)
    assert mixed.low < mixed.estimate < mixed.high


def test_a_performance_profile_is_the_share_above_each_threshold() -> None:
    profile = performance_profile([0.1, 0.2, 0.3, 0.4], [0.0, 0.25, 0.4])
    assert profile.tolist() == [1.0, 0.5, 0.0]


@pytest.mark.parametrize("bad", [[], [[]], [float("nan"), 1.0], [[[1.0]]]])
def test_scores_that_are_not_runs_by_tasks_are_refused(bad: object) -> None:
    with pytest.raises(ValueError, match="scores"):
        as_scores(bad)  # type: ignore[arg-type]


def test_bad_bootstrap_settings_are_refused() -> None:
    with pytest.raises(ValueError, match="reps"):
        bootstrap(iqm, [1.0, 2.0], reps=0)
    with pytest.raises(ValueError, match="confidence"):
        bootstrap(iqm, [1.0, 2.0], confidence=1.0)


def test_the_profile_band_brackets_the_profile_and_is_seeded() -> None:
    from trackshift.report.intervals import profile_band

    scores = np.random.default_rng(2).normal(0.3, 0.1, size=12)
    taus = np.linspace(0.0, 0.6, 13)
    low, high = profile_band(scores, taus, seed=4)
    curve = performance_profile(scores, taus)
    assert np.all(low <= curve) and np.all(curve <= high)
    assert low[0] == high[0] == 1.0 and low[-1] == high[-1] == 0.0  # all above / none above
    again = profile_band(scores, taus, seed=4)
    assert np.array_equal(again[0], low) and np.array_equal(again[1], high)
