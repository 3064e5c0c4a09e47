"""A two-sample Kolmogorov-Smirnov test on an image statistic (Kolmogorov 1933; Smirnov 1948):
the mean luma of the step's grey image, a reference window against a recent one
(:mod:`services.learner.detectors.windows`), re-referenced after each detection.

The statistic D is the largest gap between the windows' empirical distribution functions; its
p-value is the asymptotic Kolmogorov distribution's tail, Q(lambda) = 2 sum_j (-1)^(j-1)
exp(-2 j^2 lambda^2) at lambda = (sqrt(n_e) + 0.12 + 0.11 / sqrt(n_e)) D, n_e = n m / (n + m)
(Stephens 1970's small-sample correction, as Numerical Recipes' ``kstwo``). A shift is detected
when p < ``ks_alpha``. The frames stay correlated after thinning and the test runs every
``ks_stride`` samples, so ``ks_alpha`` is far below a textbook level: it is a threshold chosen on
the calibration streams (docs/METHODS.md), not a false-alarm rate.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from services.common.config_file import ConfigError
from services.learner.checks import check_number
from services.learner.detectors.base import register
from services.learner.detectors.windows import TwoWindowDetector


def ks_statistic(a: np.ndarray, b: np.ndarray) -> float:
    """The two-sample KS statistic sup_x |F_a(x) - F_b(x)| of two 1-D samples (ties handled:
    both distribution functions are taken at every distinct value)."""
    a = np.sort(np.asarray(a, dtype=np.float64))
    b = np.sort(np.asarray(b, dtype=np.float64))
    if a.size == 0 or b.size == 0:
        raise ValueError("ks_statistic: empty sample")
    values = np.concatenate([a, b])
    fa = np.searchsorted(a, values, side="right") / a.size
    fb = np.searchsorted(b, values, side="right") / b.size
    return float(np.max(np.abs(fa - fb)))


def ks_pvalue(d: float, n: int, m: int) -> float:
    """The asymptotic p-value of a two-sample KS statistic ``d`` of samples of ``n`` and ``m``.

    :param d: the statistic, in [0, 1].
    :param n: the first sample's size (>= 1).
    :param m: the second's (>= 1).
    """
    ne = n * m / (n + m)
    root = math.sqrt(ne)
    lam = (root + 0.12 + 0.11 / root) * d
    if lam < 1e-3:
        return 1.0
    total, sign = 0.0, 1.0
    for j in range(1, 101):
        term = sign * math.exp(-2.0 * j * j * lam * lam)
        total += term
        if abs(term) < 1e-12 * max(abs(total), 1e-300):
            break
        sign = -sign
    return min(1.0, max(0.0, 2.0 * total))


@dataclass(frozen=True)
class KSImageSettings:
    """The KS test's config keys (flat in ``[learner]``)."""

    ks_window: int = 200
    """Samples per window."""
    ks_thin: int = 25
    """Steps per kept sample."""
    ks_stride: int = 10
    """Kept samples between two tests."""
    ks_alpha: float = 1e-12
    """The p-value below which a shift is detected (chosen on the calibration streams)."""


@register("ks-image")
class KSImage(TwoWindowDetector):
    """The two-sample KS test of the module on the mean luma."""

    settings = KSImageSettings

    @classmethod
    def check_config(cls, values: Mapping[str, Any]) -> None:
        s = KSImageSettings(**values)
        cls.check_windows("ks", s.ks_window, s.ks_thin, s.ks_stride)
        alpha = check_number("ks_alpha", s.ks_alpha)
        if not 0 < alpha < 1:
            raise ConfigError.of_field("ks_alpha", f"must be in (0, 1), got {alpha}")

    def __init__(self, settings: Any = None) -> None:
        self.s: KSImageSettings = settings or KSImageSettings()
        super().__init__("luma", self.s.ks_window, self.s.ks_thin, self.s.ks_stride)

    def statistic(self, reference: np.ndarray, recent: np.ndarray) -> float:
        """The KS statistic D."""
        return ks_statistic(reference, recent)

    def shifted(self, reference: np.ndarray, recent: np.ndarray) -> bool:
        d = ks_statistic(reference, recent)
        return ks_pvalue(d, reference.size, recent.size) < self.s.ks_alpha
