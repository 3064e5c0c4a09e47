"""The 9 discrete actions of the study: (left, right) wheel speeds in m/s.

Index ``i`` is the paper's action ``i + 1`` (paper, Tab. "actions"). Indices 0-2 drive straight,
3-5 turn left (right wheel faster), 6-8 turn right (left wheel faster). Action 0 is "no movement",
which the reward punishes with -1 (the paper, Methods, "Reward").
"""

from __future__ import annotations

from typing import Final, Literal

ActionGroup = Literal["straight", "left", "right"]

ACTIONS: Final[tuple[tuple[float, float], ...]] = (
    (0.0, 0.0),
    (0.05, 0.05),
    (0.1, 0.1),
    (0.0, 0.05),
    (0.0, 0.1),
    (0.05, 0.1),
    (0.05, 0.0),
    (0.1, 0.0),
    (0.1, 0.05),
)
"""(left, right) wheel speeds in m/s; index i is the paper's action i + 1."""

N_ACTIONS: Final[int] = len(ACTIONS)
"""Number of discrete actions (9)."""

CONTROL_PERIOD: Final[float] = 0.2
"""Seconds an action lasts: one control step of the study's 5 Hz loop (a frame's ``sim_time``
advances by this much a step)."""

NO_MOVEMENT: Final[int] = 0
"""Index of the (0, 0) action, rewarded -1 (not terminal)."""

ACTION_GROUPS: Final[tuple[ActionGroup, ...]] = (
    "straight",
    "straight",
    "straight",
    "left",
    "left",
    "left",
    "right",
    "right",
    "right",
)
"""Direction group of each action, for the paper's action-frequency figure."""

assert len(ACTION_GROUPS) == N_ACTIONS == 9
