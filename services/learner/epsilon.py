"""Exploration schedules (docs/METHODS.md, "Agents"), pluggable by name.

The default, ``inverse-task``: at the start of sub-task t (1-based) epsilon = 1/t; after each step
epsilon <- max(epsilon_min, epsilon x (1 - epsilon_decay)). The paper gives "start 1/t, stop 0.005,
step 0.001, non-linear decay" and no formula; this is its plain reading. Before any sub-task starts
epsilon is 1 (as at t = 1).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import TYPE_CHECKING, Protocol

from services.learner.registry import Registry

if TYPE_CHECKING:  # config.py validates against SCHEDULES, so it cannot be imported here
    from services.learner.config import LearnerConfig


class EpsilonSchedule(Protocol):
    """What an agent needs from an exploration schedule."""

    value: float

    def on_subtask_start(self, index: int) -> None:
        """Sub-task ``index`` (0-based) begins."""

    def step(self) -> None:
        """One environment step was taken."""


class InverseTaskDecay:
    """epsilon = 1/t at sub-task t (1-based), then multiplicative decay to a floor.

    :param minimum: the floor (paper: 0.005).
    :param decay: the per-step relative decrease (paper: 0.001).
    """

    def __init__(self, minimum: float = 0.005, decay: float = 0.001) -> None:
        self.minimum = minimum
        self.factor = 1.0 - decay
        self.value = 1.0

    def on_subtask_start(self, index: int) -> None:
        self.value = max(self.minimum, 1.0 / (index + 1))

    def step(self) -> None:
        v = self.value * self.factor
        self.value = v if v > self.minimum else self.minimum


SCHEDULES: Registry[Callable[[float, float], EpsilonSchedule]] = Registry(
    "epsilon schedule", {"inverse-task": InverseTaskDecay}
)
"""name -> schedule class (constructor takes ``minimum`` and ``decay``); the values
``epsilon_schedule`` may take."""


def make_schedule(config: LearnerConfig) -> EpsilonSchedule:
    """The schedule ``config.epsilon_schedule`` names, with the config's floor and decay."""
    return SCHEDULES[config.epsilon_schedule](config.epsilon_min, config.epsilon_decay)
