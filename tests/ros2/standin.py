"""A stand-in ROS 2 robot and subscriber: what an rmw_zenoh node puts on the wire, written from
rmw_zenoh's documented formats with zenoh and rosbags' CDR only (none of trackshift.ros2), so
the bridge is checked against the formats, not against itself."""

from __future__ import annotations

import math
import struct
import threading
import time
from typing import Any

import numpy as np
import zenoh
from rosbags.typesys import Stores, get_typestore

JAZZY_HASHES = {
    # As `ros2 topic info -v` prints them on ROS 2 Jazzy.
    "sensor_msgs/msg/Image": "RIHS01_"
    "d31d41a9a4c4bc8eae9be757b0beed306564f7526c88ea6a4588fb9582527d47",
    "geometry_msgs/msg/Twist": "RIHS01_"
    "9c45bf16fe0983d80e3cfe750d6835843d265a9a6c46bd2e609fcddde6fb8d2a",
    "std_msgs/msg/String": "RIHS01_"
    "df668c740482bbd48fb39d76a70dfd4bd59db1288021743503259e948f6b1a18",
    "std_msgs/msg/Header": "RIHS01_"
    "f49fb3ae2cf070f793645ff749683ac6b06203e41c891e17701b1cb597ce6a01",
    "geometry_msgs/msg/Vector3": "RIHS01_"
    "cc12fe83e4c02719f1ce8070bfd14aecd40f75a96696a67a2a1f37f7dbb0765d",
}
STORE = get_typestore(Stores.ROS2_JAZZY)
IMAGE_KEY = (
    f"0/camera/image_raw/sensor_msgs::msg::dds_::Image_/{JAZZY_HASHES['sensor_msgs/msg/Image']}"
)
CMD_VEL_KEY = (
    f"0/cmd_vel/geometry_msgs::msg::dds_::Twist_/{JAZZY_HASHES['geometry_msgs/msg/Twist']}"
)
PIXEL = 0.00114  # m per camera pixel on the floor
LINE_PX = 17  # the line's width in pixels (19 mm)


def session_config(listen: str | None = None, connect: str | None = None) -> zenoh.Config:
    """A peer on loopback, multicast off: as rmw_zenoh's session config, minus the router."""
    config = zenoh.Config()
    config.insert_json5("mode", '"peer"')
    config.insert_json5("scouting/multicast/enabled", "false")
    config.insert_json5("listen/endpoints", f'["{listen}"]' if listen else "[]")
    config.insert_json5("connect/endpoints", f'["{connect}"]' if connect else "[]")
    return config


def attachment(seq: int) -> bytes:
    return struct.pack("<qqB16s", seq, time.time_ns(), 16, b"standin-robot-00")


class StandInRobot:
    """A kinematic robot over a straight line: takes Twists, publishes 100 x 5 rgb8 images of the
    line every ``period`` seconds; when the line leaves the view it puts itself back on it."""

    def __init__(self, session: zenoh.Session, period: float = 0.01) -> None:
        self.session = session
        self.period = period
        self.offset = 0.004  # the camera's centre from the line's centre, m
        self.heading = 0.05  # rad
        self.twist = (0.0, 0.0)
        self.twists: list[tuple[float, float]] = []
        self.resets = 0
        self.bad_twists = 0
        self.images = 0
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._pub = session.declare_publisher(IMAGE_KEY)
        self._sub = session.declare_subscriber(CMD_VEL_KEY, self._on_twist)
        self._thread = threading.Thread(target=self._run, daemon=True)

    def _on_twist(self, sample: zenoh.Sample) -> None:
        try:
            twist: Any = STORE.deserialize_cdr(sample.payload.to_bytes(), "geometry_msgs/msg/Twist")
        except Exception:
            self.bad_twists += 1
            return
        with self._lock:
            self.twist = (float(twist.linear.x), float(twist.angular.z))
            self.twists.append(self.twist)

    def image(self) -> np.ndarray:
        """What the camera sees: a dark line on a light floor."""
        img = np.full((5, 100, 3), 220, dtype=np.uint8)
        centre = 50 + (self.offset + 0.04 * math.sin(self.heading)) / PIXEL
        left = round(centre - LINE_PX / 2)
        img[:, max(0, left) : max(0, min(100, left + LINE_PX))] = 30
        return img

    def _run(self) -> None:
        seq = 0
        t = time.monotonic()
        while not self._stop.wait(self.period):
            now = time.monotonic()
            dt, t = now - t, now
            with self._lock:
                v, w = self.twist
            self.heading += w * dt
            self.offset -= v * math.sin(self.heading) * dt
            centre = 50 + (self.offset + 0.04 * math.sin(self.heading)) / PIXEL
            lost = not (LINE_PX / 2 < centre < 100 - LINE_PX / 2)
            img = self.image()
            header = STORE.types["std_msgs/msg/Header"](
                stamp=STORE.types["builtin_interfaces/msg/Time"](sec=int(now), nanosec=0),
                frame_id="camera",
            )
            msg = STORE.types["sensor_msgs/msg/Image"](
                header=header,
                height=5,
                width=100,
                encoding="rgb8",
                is_bigendian=0,
                step=300,
                data=img.reshape(-1),
            )
            seq += 1
            self._pub.put(
                bytes(STORE.serialize_cdr(msg, "sensor_msgs/msg/Image")), attachment=attachment(seq)
            )
            self.images += 1
            if lost and len(self.twists) and self.twist == (0.0, 0.0):
                # The bridge stopped us after losing the line: back on it, as a reset would.
                self.offset, self.heading = 0.004, 0.05
                self.resets += 1

    def __enter__(self) -> StandInRobot:
        self._thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._stop.set()
        self._thread.join(timeout=5)
        self._sub.undeclare()
        self._pub.undeclare()
