"""The two-window scheme of the distribution tests (``ks-image``, ``wasserstein``).

After the start and after each detection the next ``window`` kept samples form the reference;
the latest ``window`` kept samples after it form the recent window, compared with the reference
every ``stride`` kept samples. One step in ``thin`` is kept: consecutive frames of a
line-follower are nearly alike, and thinning makes the windows' samples closer to the
independent draws the tests assume. A detection therefore needs at least 2 x window x thin steps
after the last one: the minimum gap.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from services.learner.checks import check_int
from services.learner.detectors.base import (
    Detector,
    StepSignal,
    state_floats,
    state_int,
)


class TwoWindowDetector(Detector):
    """A reference window against a sliding recent one; :meth:`shifted` is the test.

    :param signal: the watched scalar's name.
    :param window: samples per window.
    :param thin: steps per kept sample.
    :param stride: kept samples between two tests.
    """

    def __init__(self, signal: str, window: int, thin: int, stride: int) -> None:
        super().__init__()
        self.signal = signal
        self.window = window
        self.thin = thin
        self.stride = stride
        self.reference: list[float] = []
        self.recent: deque[float] = deque(maxlen=window)
        self.phase = 0
        """Steps since the last kept sample (a sample is kept when it reaches ``thin``)."""
        self.fresh = 0
        """Recent samples kept since the last test."""

    @staticmethod
    def check_windows(prefix: str, window: int, thin: int, stride: int) -> None:
        """Check the scheme's three config keys, named ``<prefix>_window`` and so on.

        :raises ConfigError: naming the bad key.
        """
        check_int(f"{prefix}_window", window, 10, 100_000)
        check_int(f"{prefix}_thin", thin, 1, 100_000)
        check_int(f"{prefix}_stride", stride, 1, 100_000)

    def shifted(self, reference: np.ndarray, recent: np.ndarray) -> bool:
        """Whether ``recent`` differs from ``reference`` (equal lengths)."""
        raise NotImplementedError

    def statistic(self, reference: np.ndarray, recent: np.ndarray) -> float:
        """How far apart the two samples are in the test's own measure (larger: further)."""
        raise NotImplementedError

    @property
    def settled(self) -> bool:
        """The reference window is full: the current context's sample is complete."""
        return len(self.reference) >= self.window

    def nearest(self, known: Mapping[int, Sequence[float]]) -> int | None:
        """Recognition: of the earlier contexts' references ``known`` (id -> a full window),
        the one this test cannot tell from the current, full reference (the nearest by
        :meth:`statistic` when several pass), or None: a context not seen before.

        :raises ValueError: the current reference is not full.
        """
        if not self.settled:
            raise ValueError("nearest: the current reference window is not full yet")
        current = np.asarray(self.reference, dtype=np.float64)
        best: tuple[float, int] | None = None
        for key, sample in known.items():
            earlier = np.asarray(sample, dtype=np.float64)
            if self.shifted(earlier, current):
                continue
            distance = self.statistic(earlier, current)
            if best is None or distance < best[0]:
                best = (distance, key)
        return None if best is None else best[1]

    def update(self, signal: StepSignal) -> bool:
        super().update(signal)
        x = self.watched(signal, self.signal)
        if x is None:
            return False
        self.phase += 1
        if self.phase < self.thin:
            return False
        self.phase = 0
        if len(self.reference) < self.window:
            self.reference.append(x)
            return False
        self.recent.append(x)
        self.fresh += 1
        if len(self.recent) < self.window or self.fresh < self.stride:
            return False
        self.fresh = 0
        ref = np.asarray(self.reference, dtype=np.float64)
        fired = self.shifted(ref, np.asarray(self.recent, dtype=np.float64))
        if fired:
            self.reference.clear()
            self.recent.clear()
        return fired

    def state_dict(self) -> dict[str, Any]:
        return {
            **super().state_dict(),
            "reference": list(self.reference),
            "recent": list(self.recent),
            "phase": self.phase,
            "fresh": self.fresh,
        }

    def load_state_dict(self, state: Mapping[str, Any]) -> None:
        super().load_state_dict(state)
        reference = state_floats(state, "reference")
        recent = state_floats(state, "recent")
        if len(reference) > self.window or len(recent) > self.window:
            raise ValueError(f"detector: windows longer than {self.window} samples")
        self.reference = reference
        self.recent = deque(recent, maxlen=self.window)
        self.phase = state_int(state, "phase")
        self.fresh = state_int(state, "fresh")
