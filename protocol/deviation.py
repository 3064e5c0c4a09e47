"""The deviation d of a frame in the unit the reward and the report use.

d is the pixel column of the line's left edge in the camera image, in [0, W]; the reward peaks at
d = W/2 (the paper's Eq. "reward"). Normalised, e = (d - W/2) / (W/2) lies in [-1, 1], 0 on the
line: what the simulator's reward, the report's deviation figure and the recording show.
"""

from __future__ import annotations

from typing import overload

from protocol.messages import IMAGE_WIDTH


@overload
def normalised_deviation(d: float) -> float: ...
@overload
def normalised_deviation(d: None) -> None: ...
@overload
def normalised_deviation(d: float | None) -> float | None: ...
def normalised_deviation(d: float | None) -> float | None:
    """(d - W/2) / (W/2) in [-1, 1], or None when there is no edge.

    :param d: the deviation in pixels, or None
    """
    return None if d is None else (d - IMAGE_WIDTH / 2) / (IMAGE_WIDTH / 2)
