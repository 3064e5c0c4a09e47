"""The paper's reward on the measured deviation d.

r = 0.5 - |(d - W/2) / (W/2)| in [-0.5, 0.5]; -1.0 when no edge is found (terminal) and for the
no-movement action (not terminal). Paper, Eq. "reward".
"""

from __future__ import annotations

from protocol.actions import NO_MOVEMENT
from protocol.deviation import normalised_deviation

LOST_REWARD = -1.0
"""Reward when the line is lost (terminal) or the robot is told not to move."""


def reward(d: float | None, action: int) -> tuple[float, bool]:
    """The reward of an action that led to a frame with deviation d.

    :param d: deviation of the new frame in pixels, or None when no edge was found
    :param action: the action index the agent chose (0 is "no movement")
    :return: (reward, terminal)
    """
    if d is None:
        return LOST_REWARD, True
    if action == NO_MOVEMENT:
        return LOST_REWARD, False
    return 0.5 - abs(normalised_deviation(d)), False
