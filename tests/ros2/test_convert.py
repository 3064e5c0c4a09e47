"""Wheel speeds to Twists and back, and a robot's camera images to trackshift's 5 x 100 strip."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest

from protocol.actions import ACTIONS
from trackshift.ros2.convert import camera_image, twist_of_wheels, wheels_of_twist


@pytest.mark.parametrize("wheels", ACTIONS)
def test_every_actions_twist_gives_its_wheel_speeds_back(wheels: tuple[float, float]) -> None:
    twist = twist_of_wheels(*wheels)
    assert twist.linear.x == pytest.approx(sum(wheels) / 2)
    assert wheels_of_twist(twist) == pytest.approx(wheels)


def test_a_faster_right_wheel_turns_left() -> None:
    assert twist_of_wheels(0.0, 0.1).angular.z > 0  # REP 103: counter-clockwise is positive


def image(width: int, height: int, encoding: str, data: np.ndarray, step: int | None = None):
    channels = data.size // (width * height) if step is None else None
    return SimpleNamespace(
        width=width,
        height=height,
        encoding=encoding,
        data=data.reshape(-1),
        step=step if step is not None else width * (channels or 1),
    )


def test_rgb8_of_the_right_size_is_taken_as_it_is() -> None:
    pixels = np.random.default_rng(0).integers(0, 256, (5, 100, 3), dtype=np.uint8)
    out = camera_image(image(100, 5, "rgb8", pixels))
    assert out.dtype == np.uint8 and out.shape == (5, 100, 3) and np.array_equal(out, pixels)


def test_bgr8_and_mono8_become_rgb() -> None:
    rgb = np.zeros((5, 100, 3), dtype=np.uint8)
    rgb[..., 0] = 200
    assert np.array_equal(camera_image(image(100, 5, "bgr8", rgb[..., ::-1].copy())), rgb)
    grey = np.full((5, 100), 77, dtype=np.uint8)
    assert (camera_image(image(100, 5, "mono8", grey)) == 77).all()


def test_row_padding_is_skipped() -> None:
    pixels = np.full((5, 100, 3), 9, dtype=np.uint8)
    padded = np.zeros((5, 304), dtype=np.uint8)
    padded[:, :300] = pixels.reshape(5, 300)
    assert np.array_equal(camera_image(image(100, 5, "rgb8", padded, step=304)), pixels)


def test_a_bigger_image_is_averaged_down_to_the_strip() -> None:
    big = np.full((50, 400, 3), 220, dtype=np.uint8)
    big[:, 200:240] = 30  # a dark line: columns 50..60 of the strip
    out = camera_image(image(400, 50, "rgb8", big))
    assert out.shape == (5, 100, 3)
    assert (out[:, 50:60] == 30).all() and (out[:, :49] == 220).all()


@pytest.mark.parametrize(
    ("msg", "match"),
    [
        (image(100, 5, "yuv422", np.zeros(1000, np.uint8), step=200), "encoding"),
        (image(100, 5, "rgb8", np.zeros(1400, np.uint8), step=300), "data has 1400 bytes"),
        (image(100, 5, "rgb8", np.zeros(1500, np.uint8), step=200), "shorter than a row"),
        (image(0, 5, "rgb8", np.zeros(0, np.uint8), step=0), "image size"),
        (image(5000, 5000, "mono8", np.zeros(1, np.uint8), step=5000), "image size"),
    ],
)
def test_images_that_do_not_fit_together_are_refused(msg: SimpleNamespace, match: str) -> None:
    with pytest.raises(ValueError, match=match):
        camera_image(msg)
