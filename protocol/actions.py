"""The 9 discrete actions of the study: (left, right) wheel speeds in m/s.

Index ``i`` is the paper's action ``i + 1`` (paper, Tab. "actions"). Index 0 is "no movement",
which the reward punishes with -1 (the paper, Methods, "Reward"), 1-2 drive straight, 3-5 turn
left (right wheel faster), 6-8 turn right (left wheel faster). The groups and labels figures show
are derived from the speeds, so they follow the table if it changes.
"""

from __future__ import annotations

from typing import Final, Literal

ActionGroup = Literal["stop", "straight", "left", "right", "spin"]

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


def action_group(left: float, right: float) -> ActionGroup:
    """What a pair of wheel speeds does: ``stop`` (both 0), ``spin`` (wheels in opposite
    directions: turns on the spot), ``straight`` (equal speeds), ``left`` (right wheel faster: the
    robot turns counter-clockwise), ``right`` (left wheel faster).

    :param left: left wheel speed, m/s.
    :param right: right wheel speed, m/s.
    """
    if left == 0.0 and right == 0.0:
        return "stop"
    if left * right < 0.0:
        return "spin"
    if left == right:
        return "straight"
    return "left" if right > left else "right"


ACTION_GROUPS: Final[tuple[ActionGroup, ...]] = tuple(action_group(lw, rw) for lw, rw in ACTIONS)
"""Group of each action (:func:`action_group` of its speeds), for the action-frequency figure."""


def action_label(index: int) -> str:
    """The paper's number of action ``index`` and its (left, right) wheel speeds in cm/s, e.g.
    ``"4 (0, 5)"``: how figures and recordings name an action.

    :param index: 0 .. N_ACTIONS - 1.
    """
    left, right = ACTIONS[index]
    return f"{index + 1} ({left * 100:g}, {right * 100:g})"


ACTION_LABEL_UNIT: Final[str] = "(left, right wheel speed in cm/s)"
"""What the numbers in :func:`action_label` are, for an axis or legend title."""
