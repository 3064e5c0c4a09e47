"""Scenes: what the camera sees of the line and the floor.

A scene colours the line-coverage image (0 = floor, 1 = line) and says how to find the line in the
grey image: its polarity and a fixed threshold. d stays the line's LEFT edge in every scene,
detected with the scene's polarity, so that one pose gives the same d and reward in every scene;
only what the learner sees changes (docs/WORLD.md, "Scenes").
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

Polarity = Literal["dark_line", "light_line"]

GREY_WEIGHTS = (0.299, 0.587, 0.114)
"""RGB -> grey luminance weights (ITU-R BT.601, what ``cv2.COLOR_RGB2GRAY`` uses)."""


def grey_level(rgb: tuple[int, int, int]) -> float:
    """Grey level of an RGB colour with :data:`GREY_WEIGHTS`.

    :param rgb: (red, green, blue), 0..255
    """
    return sum(w * c for w, c in zip(GREY_WEIGHTS, rgb, strict=True))


@dataclass(frozen=True)
class Scene:
    """Line and floor colours and how the line is detected in the grey image."""

    name: str
    """Scene name."""
    line_rgb: tuple[int, int, int]
    """Colour of the line, RGB 0..255."""
    floor_rgb: tuple[int, int, int]
    """Colour of the floor, RGB 0..255."""
    polarity: Polarity
    """``dark_line``: the line is darker than the floor; ``light_line``: lighter."""
    threshold: float
    """Grey level separating line from floor on the column means (midway between the two, so
    the detected edge sits where half a pixel is covered, whatever the contrast)."""

    def __post_init__(self) -> None:
        line, floor = grey_level(self.line_rgb), grey_level(self.floor_rgb)
        for label, rgb in (("line_rgb", self.line_rgb), ("floor_rgb", self.floor_rgb)):
            if len(rgb) != 3 or any(not 0 <= c <= 255 for c in rgb):
                raise ValueError(f"scene {self.name!r}: {label} must be 3 values in 0..255")
        if self.polarity not in ("dark_line", "light_line"):
            raise ValueError(f"scene {self.name!r}: polarity must be 'dark_line' or 'light_line'")
        dark = self.polarity == "dark_line"
        if (line < floor) != dark:
            raise ValueError(
                f"scene {self.name!r}: polarity {self.polarity!r} but the line's grey level is "
                f"{line:.1f} and the floor's {floor:.1f}"
            )
        if not min(line, floor) < self.threshold < max(line, floor):
            raise ValueError(
                f"scene {self.name!r}: threshold {self.threshold} must lie between the line's "
                f"grey level {line:.1f} and the floor's {floor:.1f}"
            )

    @property
    def line_grey(self) -> float:
        """Grey level of the line."""
        return grey_level(self.line_rgb)

    @property
    def floor_grey(self) -> float:
        """Grey level of the floor."""
        return grey_level(self.floor_rgb)


def _scene(name: str, line: tuple[int, int, int], floor: tuple[int, int, int]) -> Scene:
    lg, fg = grey_level(line), grey_level(floor)
    return Scene(name, line, floor, "dark_line" if lg < fg else "light_line", (lg + fg) / 2)


SCENES: dict[str, Scene] = {
    s.name: s
    for s in (
        # The paper's look: near black on a light floor.
        _scene("default", (30, 30, 30), (220, 220, 220)),
        # Low contrast: a dark blue line (grey ~54) on a mid grey floor (130).
        _scene("blue_grey", (30, 45, 160), (130, 130, 130)),
        # Colour line-following variants of the same group: red (grey ~88) on beige (~210).
        _scene("red_beige", (200, 40, 40), (225, 210, 175)),
        # Light line on a dark floor: the light-to-dark step is now the line's RIGHT edge.
        _scene("inverted", (220, 220, 220), (30, 30, 30)),
    )
}
"""The named scenes."""


def get_scene(name: str) -> Scene:
    """Look a scene up by name.

    :param name: one of :data:`SCENES`
    :raises ValueError: unknown name, listing the known ones
    """
    try:
        return SCENES[name]
    except KeyError:
        raise ValueError(f"unknown scene {name!r}; known scenes: {', '.join(SCENES)}") from None
