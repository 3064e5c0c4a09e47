"""trackshift messages to ROS 2 messages and back: images, steps, sub-task events, velocities.

Conventions (REP 103): a Twist's ``linear.x`` is forward speed in m/s, ``angular.z`` the turn
rate in rad/s, positive to the left. A differential drive with wheel speeds (l, r) on an axle of
width b moves at v = (l + r) / 2 and turns at w = (r - l) / b; b is the 3pi's 9 cm
(docs/WORLD.md). Pure functions: no Zenoh here.
"""

from __future__ import annotations

import json
import math
from typing import Any, Final

import cv2
import numpy as np
from numpy.typing import NDArray

from protocol.messages import IMAGE_SHAPE, Frame, SubtaskEvent
from services.simulator.robot import WHEEL_SEPARATION
from trackshift.ros2.types import IMAGE, STEP, SUBTASK_EVENT, TWIST, message_class

CAMERA_FRAME_ID: Final[str] = "camera"
"""``header.frame_id`` of the images and steps the bridge publishes."""
ENCODINGS: Final[dict[str, tuple[int, tuple[int, ...]]]] = {
    "rgb8": (3, (0, 1, 2)),
    "bgr8": (3, (2, 1, 0)),
    "rgba8": (4, (0, 1, 2)),
    "bgra8": (4, (2, 1, 0)),
    "mono8": (1, (0, 0, 0)),
}
"""Image encodings a robot's camera may send: channels, and which give R, G and B."""
MAX_IMAGE_PIXELS: Final[int] = 4096 * 4096
"""Largest image taken from a robot (a guard against a forged header)."""


def _stamp(seconds: float) -> Any:
    whole = math.floor(seconds)
    nanosec = min(round((seconds - whole) * 1e9), 999_999_999)
    return message_class("builtin_interfaces/msg/Time")(sec=int(whole), nanosec=nanosec)


def _header(seconds: float) -> Any:
    return message_class("std_msgs/msg/Header")(stamp=_stamp(seconds), frame_id=CAMERA_FRAME_ID)


def image_message(frame: Frame) -> Any:
    """A frame's camera image as ``sensor_msgs/msg/Image``: rgb8, 100 wide and 5 high, row 0
    the farthest ahead, stamped with the env's time (``sim_time``)."""
    height, width, channels = IMAGE_SHAPE
    return message_class(IMAGE)(
        header=_header(frame.sim_time),
        height=height,
        width=width,
        encoding="rgb8",
        is_bigendian=0,
        step=width * channels,
        data=np.ascontiguousarray(frame.image).reshape(-1),
    )


def step_message(frame: Frame) -> Any:
    """What a frame carries besides its image, as ``trackshift_msgs/msg/Step``."""
    x, y, heading = frame.pose
    return message_class(STEP)(
        header=_header(frame.sim_time),
        env=frame.env,
        seq=frame.seq,
        step=frame.step,
        subtask=frame.subtask,
        episode=frame.episode,
        episode_step=frame.episode_step,
        reward=frame.reward,
        line_found=frame.deviation is not None,
        deviation=math.nan if frame.deviation is None else frame.deviation,
        terminated=frame.terminated,
        truncated=frame.truncated,
        first=frame.first,
        subtask_end=frame.subtask_end,
        applied_action=-1 if frame.applied_action is None else frame.applied_action,
        x=x,
        y=y,
        heading=heading,
        progress=frame.progress,
    )


def subtask_message(event: SubtaskEvent) -> Any:
    """A sub-task event as ``trackshift_msgs/msg/SubtaskEvent`` (overrides as JSON text)."""
    return message_class(SUBTASK_EVENT)(
        env=event.env,
        kind=event.kind,
        index=event.index,
        track=event.track,
        steps=event.steps,
        overrides_json=json.dumps(event.overrides, sort_keys=True, separators=(",", ":")),
        at_step=event.at_step,
        count=event.count,
    )


def twist_of_wheels(left: float, right: float) -> Any:
    """The ``geometry_msgs/msg/Twist`` of a pair of wheel speeds (m/s) on the 3pi's axle."""
    vector3 = message_class("geometry_msgs/msg/Vector3")
    return message_class(TWIST)(
        linear=vector3(x=(left + right) / 2.0, y=0.0, z=0.0),
        angular=vector3(x=0.0, y=0.0, z=(right - left) / WHEEL_SEPARATION),
    )


def wheels_of_twist(twist: Any) -> tuple[float, float]:
    """The (left, right) wheel speeds that give ``twist``'s forward speed and turn rate."""
    v, w = float(twist.linear.x), float(twist.angular.z)
    half = w * WHEEL_SEPARATION / 2.0
    return v - half, v + half


def camera_image(image: Any) -> NDArray[np.uint8]:
    """A robot's ``sensor_msgs/msg/Image`` as a trackshift camera image, (5, 100, 3) uint8 RGB.

    An image of another size is resized to 100 x 5 by pixel-area averaging, so the whole view
    becomes the strip (crop it on the ROS side first, e.g. with image_proc, to keep the rows
    just ahead of the robot). `ValueError` for an encoding other than `ENCODINGS`, or a size,
    row step or data length that do not fit together.
    """
    encoding = str(image.encoding)
    if encoding not in ENCODINGS:
        raise ValueError(f"image encoding {encoding!r}: expected one of {', '.join(ENCODINGS)}")
    channels, rgb = ENCODINGS[encoding]
    height, width, step = int(image.height), int(image.width), int(image.step)
    if not (height > 0 and width > 0 and height * width <= MAX_IMAGE_PIXELS):
        raise ValueError(f"image size {width} x {height}: expected 1..{MAX_IMAGE_PIXELS} pixels")
    if step < width * channels:
        raise ValueError(f"image step {step} is shorter than a row ({width * channels} bytes)")
    data = np.asarray(image.data, dtype=np.uint8)
    if data.size < step * height:
        raise ValueError(f"image data has {data.size} bytes, {step * height} expected")
    rows = data[: step * height].reshape(height, step)[:, : width * channels]
    pixels = np.ascontiguousarray(rows.reshape(height, width, channels)[:, :, list(rgb)])
    out_h, out_w = IMAGE_SHAPE[0], IMAGE_SHAPE[1]
    if (height, width) != (out_h, out_w):
        resized = cv2.resize(pixels, (out_w, out_h), interpolation=cv2.INTER_AREA)
        return np.ascontiguousarray(resized, dtype=np.uint8)
    return pixels
