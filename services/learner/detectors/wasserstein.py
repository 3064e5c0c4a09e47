"""Statistical context detection by the 1-D Wasserstein distance, in the spirit of Dick et al.
2024, "Statistical context detection for deep lifelong reinforcement learning": the distance
between a reference window and a recent window of one scalar
(:mod:`services.learner.detectors.windows`), re-referenced after each detection.

For two windows of n samples each the 1-Wasserstein distance is the mean absolute difference of
their sorted samples (the area between the quantile functions). It is divided by the reference's
standard deviation, so that ``wd_threshold`` is in the signal's own spread whatever its units,
and a shift is detected when the scaled distance exceeds it. Dick et al. set the threshold from
the distances' distribution; here it is fixed, chosen on the calibration streams
(docs/METHODS.md).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from services.common.config_file import ConfigError
from services.learner.checks import check_number
from services.learner.detectors.base import check_signal, register
from services.learner.detectors.windows import TwoWindowDetector

MIN_SCALE = 1e-3
"""Floor of the reference's standard deviation (a constant reference stream)."""


def wasserstein_1d(a: np.ndarray, b: np.ndarray) -> float:
    """The 1-Wasserstein distance of two 1-D samples of equal size."""
    a = np.sort(np.asarray(a, dtype=np.float64))
    b = np.sort(np.asarray(b, dtype=np.float64))
    if a.size != b.size or a.size == 0:
        raise ValueError(f"wasserstein_1d: samples of {a.size} and {b.size}, need equal sizes")
    return float(np.mean(np.abs(a - b)))


@dataclass(frozen=True)
class WassersteinSettings:
    """The Wasserstein detector's config keys (flat in ``[learner]``)."""

    wd_signal: str = "luma"
    """The watched scalar: "reward", "loss" or "luma"."""
    wd_window: int = 200
    """Samples per window."""
    wd_thin: int = 10
    """Steps per kept sample."""
    wd_stride: int = 20
    """Kept samples between two comparisons."""
    wd_threshold: float = 1.5
    """The distance, in reference standard deviations, that signals a shift (chosen on the
    calibration streams)."""


@register("wasserstein")
class Wasserstein(TwoWindowDetector):
    """The scaled 1-D Wasserstein distance of the module between the two windows."""

    settings = WassersteinSettings

    @classmethod
    def check_config(cls, values: Mapping[str, Any]) -> None:
        s = WassersteinSettings(**values)
        check_signal("wd_signal", s.wd_signal)
        cls.check_windows("wd", s.wd_window, s.wd_thin, s.wd_stride)
        if check_number("wd_threshold", s.wd_threshold) <= 0:
            raise ConfigError.of_field("wd_threshold", f"must be > 0, got {s.wd_threshold}")

    def __init__(self, settings: Any = None) -> None:
        self.s: WassersteinSettings = settings or WassersteinSettings()
        super().__init__(self.s.wd_signal, self.s.wd_window, self.s.wd_thin, self.s.wd_stride)

    def statistic(self, reference: np.ndarray, recent: np.ndarray) -> float:
        """The distance in the reference's standard deviations."""
        scale = max(float(np.std(reference)), MIN_SCALE)
        return wasserstein_1d(reference, recent) / scale

    def shifted(self, reference: np.ndarray, recent: np.ndarray) -> bool:
        return self.statistic(reference, recent) > self.s.wd_threshold
