"""Hand controllers: baselines that drive the robot from the measured deviation alone.

They use only the paper's 9 actions of ``protocol.actions`` (action 0, no movement, is never used)
and are called with the normalised deviation e = (d - W/2) / (W/2) of each frame: e > 0 means the
line's left edge is right of the image centre, so the robot turns right. The simulator's tests use
them to show every scene and setting can be held (``tests/simulator``), ``bench/learnability.py`` as
the bar a learner is measured against. ``MIRROR`` maps an action to the one with left and right
swapped, the right action for the ``crossed_wheels`` setting.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import ClassVar, Protocol

MIRROR = (0, 1, 2, 6, 7, 8, 3, 4, 5)
"""Action i with left and right swapped."""


def proportional_action(e: float) -> int:
    """The slow proportional rule: straight at 0.05 m/s, gentle or hard pivots by |e|.

    :param e: the normalised deviation in [-1, 1].
    """
    if e > 0.4:
        return 7  # (0.1, 0): hard right
    if e > 0.1:
        return 6  # (0.05, 0): gentle right
    if e < -0.4:
        return 4  # (0, 0.1): hard left
    if e < -0.1:
        return 3  # (0, 0.05): gentle left
    return 1  # (0.05, 0.05)


class Controller(Protocol):
    """A hand controller: called with the normalised deviation (d - 50) / 50 of each frame."""

    name: str

    def reset(self) -> None: ...
    def __call__(self, e: float) -> int: ...


class SlowBangBang:
    """Two actions: pivot right (0.05, 0) when the edge is right of centre, else left (0, 0.05).

    e > 0 means the line's left edge is right of the image centre, so the robot turns right.
    """

    name = "bang_bang"

    def reset(self) -> None:
        """Stateless."""

    def __call__(self, e: float) -> int:
        return 6 if e > 0 else 3


class SlowProportional:
    """:func:`proportional_action` as a controller."""

    name = "proportional"

    def reset(self) -> None:
        """Stateless."""

    def __call__(self, e: float) -> int:
        return proportional_action(e)


class ProportionalDerivative:
    """u = kp e + kd (e - e_prev), rounded to a turn level in -2..2 (hard left .. hard right).

    The derivative term anticipates where the pending command and the motor lag are taking the
    robot, which a deviation-only controller cannot see. Gains (kp 4, kd 8) were picked on a 4 x 4
    grid, 2,000 steps of straight and slalom in the default world; the levels are the slow
    proportional's actions.

    :param kp: proportional gain (turn levels per unit of e).
    :param kd: derivative gain (turn levels per unit of e's change in one step).
    """

    name = "pd"
    LEVELS: ClassVar[dict[int, int]] = {-2: 4, -1: 3, 0: 1, 1: 6, 2: 7}
    """Turn level -> action: (0, .1), (0, .05), (.05, .05), (.05, 0), (.1, 0)."""

    def __init__(self, kp: float = 4.0, kd: float = 8.0) -> None:
        self.kp = kp
        self.kd = kd
        self._prev: float | None = None

    def reset(self) -> None:
        """A new episode: no previous error."""
        self._prev = None

    def __call__(self, e: float) -> int:
        de = 0.0 if self._prev is None else e - self._prev
        self._prev = e
        level = round(max(-2.0, min(2.0, self.kp * e + self.kd * de)))
        return self.LEVELS[level]


CONTROLLERS: tuple[Callable[[], Controller], ...] = (
    SlowBangBang,
    SlowProportional,
    ProportionalDerivative,
)
