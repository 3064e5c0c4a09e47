"""Page-Hinkley: a two-sided cumulative-sum test on a per-step scalar (Page 1954, "Continuous
inspection schemes"; Hinkley 1971, "Inference about the change-point from cumulative sum tests").

The stream (the reward by default) is averaged over blocks of ``ph_block`` steps, which tames
the step-to-step correlation of an RL stream. Every block mean x since the start or the last
detection enters the running mean m and standard deviation s (Welford's), as in Page-Hinkley the
mean is that of all the samples so far, which follows a learning agent's slow rise; after the
first ``ph_warmup`` steps (no test meanwhile: the warm-up is also the minimum gap between two
detections) each block mean gives z = (x - m) / s, with m and s from the blocks before it, and
the sums

    g_down <- max(0, g_down - z - delta),    g_up <- max(0, g_up + z - delta)

and a shift is detected when the watched sum (``ph_direction``) exceeds ``ph_threshold``.
A shift of k standard deviations (k > delta) is then found about threshold / (k - delta) blocks
after it. ``down`` is the default for the reward: a new task lowers it, while learning within a
task raises it, which ``both`` would take for a shift.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

from services.common.config_file import ConfigError
from services.learner.checks import MAX_PERIOD, check_int, check_number
from services.learner.detectors.base import (
    Detector,
    StepSignal,
    check_signal,
    register,
    state_float,
    state_int,
)

DIRECTIONS = ("down", "up", "both")
MIN_SCALE = 1e-3
"""Floor of the reference standard deviation: a constant warm-up stream does not make every
later wobble infinitely significant."""


@dataclass(frozen=True)
class PageHinkleySettings:
    """Page-Hinkley's config keys (flat in ``[learner]``)."""

    ph_signal: str = "reward"
    """The watched scalar: "reward", "loss" or "luma"."""
    ph_direction: str = "down"
    """The shift looked for: "down" (a fall of the signal), "up" or "both"."""
    ph_block: int = 100
    """Steps averaged into one test sample."""
    ph_warmup: int = 5_000
    """Steps after the start and after each detection during which nothing is detected (the
    running mean and spread settle)."""
    ph_delta: float = 0.5
    """The drift allowance, in reference standard deviations of a block mean."""
    ph_threshold: float = 12.0
    """The cumulative sum, in reference standard deviations, that signals a shift (chosen on
    the calibration streams of docs/METHODS.md)."""


@register("page-hinkley")
class PageHinkley(Detector):
    """The two-sided cumulative-sum test of the module on block means of one scalar."""

    settings = PageHinkleySettings

    @classmethod
    def check_config(cls, values: Mapping[str, Any]) -> None:
        s = PageHinkleySettings(**values)
        check_signal("ph_signal", s.ph_signal)
        if s.ph_direction not in DIRECTIONS:
            raise ConfigError.of_field(
                "ph_direction",
                f"unknown value {s.ph_direction!r}; expected one of {', '.join(DIRECTIONS)}",
            )
        check_int("ph_block", s.ph_block, 1, 100_000)
        check_int("ph_warmup", s.ph_warmup, 0, MAX_PERIOD)
        if s.ph_warmup < 2 * s.ph_block:
            raise ConfigError.of_field(
                "ph_warmup",
                f"must hold at least two blocks ({2 * s.ph_block} steps) to estimate the "
                f"reference's spread, got {s.ph_warmup}",
            )
        check_number("ph_delta", s.ph_delta, minimum=0)
        if check_number("ph_threshold", s.ph_threshold) <= 0:
            raise ConfigError.of_field("ph_threshold", f"must be > 0, got {s.ph_threshold}")

    def __init__(self, settings: Any = None) -> None:
        super().__init__(settings)
        self.s: PageHinkleySettings = settings or PageHinkleySettings()
        self._restart()

    def _restart(self) -> None:
        """Start a new reference: the warm-up begins at the next step."""
        self.since = 0
        """Steps fed since the start or the last detection."""
        self.block_sum = 0.0
        self.block_n = 0
        self.ref_n = 0
        self.ref_mean = 0.0
        self.ref_m2 = 0.0
        """Welford's running mean and sum of squared deviations of the block means so far."""
        self.g_down = 0.0
        self.g_up = 0.0

    def update(self, signal: StepSignal) -> bool:
        super().update(signal)
        x = self.watched(signal, self.s.ph_signal)
        if x is None:
            return False
        self.since += 1
        self.block_sum += x
        self.block_n += 1
        if self.block_n < self.s.ph_block:
            return False
        mean = self.block_sum / self.block_n
        self.block_sum, self.block_n = 0.0, 0
        fired = False
        if self.since > self.s.ph_warmup:
            scale = max(math.sqrt(self.ref_m2 / max(self.ref_n - 1, 1)), MIN_SCALE)
            z = (mean - self.ref_mean) / scale
            self.g_down = max(0.0, self.g_down - z - self.s.ph_delta)
            self.g_up = max(0.0, self.g_up + z - self.s.ph_delta)
            direction = self.s.ph_direction
            fired = (direction != "up" and self.g_down > self.s.ph_threshold) or (
                direction != "down" and self.g_up > self.s.ph_threshold
            )
        if fired:
            self._restart()
            return True
        self.ref_n += 1
        d = mean - self.ref_mean
        self.ref_mean += d / self.ref_n
        self.ref_m2 += d * (mean - self.ref_mean)
        return False

    def state_dict(self) -> dict[str, Any]:
        return {
            **super().state_dict(),
            "since": self.since,
            "block_sum": self.block_sum,
            "block_n": self.block_n,
            "ref_n": self.ref_n,
            "ref_mean": self.ref_mean,
            "ref_m2": self.ref_m2,
            "g_down": self.g_down,
            "g_up": self.g_up,
        }

    def load_state_dict(self, state: Mapping[str, Any]) -> None:
        super().load_state_dict(state)
        self.since = state_int(state, "since")
        self.block_sum = state_float(state, "block_sum")
        self.block_n = state_int(state, "block_n")
        self.ref_n = state_int(state, "ref_n")
        self.ref_mean = state_float(state, "ref_mean")
        self.ref_m2 = state_float(state, "ref_m2")
        self.g_down = state_float(state, "g_down")
        self.g_up = state_float(state, "g_up")
