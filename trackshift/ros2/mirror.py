"""A run's traffic as ROS 2 topics: which topic each message goes to, and what it becomes.

For each bridged env ``<env>`` under the namespace ``<ns>`` (default ``/trackshift``):

| topic | type | from |
| --- | --- | --- |
| ``<ns>/<env>/image`` | ``sensor_msgs/msg/Image`` | each new frame's camera image |
| ``<ns>/<env>/step`` | ``trackshift_msgs/msg/Step`` | each new frame's reward, deviation, flags |
| ``<ns>/<env>/subtask`` | ``trackshift_msgs/msg/SubtaskEvent`` | each sub-task event |
| ``<ns>/<env>/cmd_vel`` | ``geometry_msgs/msg/Twist`` | each new command's wheel speeds |

A ROS 2 name allows no ``-``, so an env id's ``-`` becomes ``_`` (``eval-r1-c0`` ->
``eval_r1_c0``). Re-sent frames and commands (the lockstep loop's, docs/PROTOCOL.md section 7)
are published once. Pure logic: no Zenoh here.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Final, Literal

from protocol.keys import check_id
from protocol.messages import Command, Frame, SubtaskEvent
from trackshift.ros2.convert import image_message, step_message, subtask_message, twist_of_wheels
from trackshift.ros2.graph import check_name
from trackshift.ros2.types import IMAGE, STEP, SUBTASK_EVENT, TWIST

DEFAULT_NAMESPACE: Final[str] = "/trackshift"
"""Where the run's topics go by default."""
Channel = Literal["image", "step", "subtask", "cmd_vel"]
CHANNELS: Final[dict[Channel, str]] = {
    "image": IMAGE,
    "step": STEP,
    "subtask": SUBTASK_EVENT,
    "cmd_vel": TWIST,
}
"""Each env's topics (the last chunk of the name) and their types."""


def ros_name(env: str) -> str:
    """An env id as a ROS 2 name token: ``-`` -> ``_``; ``env_`` in front of a leading digit."""
    token = check_id(env, "env id").replace("-", "_")
    return f"env_{token}" if token[0].isdigit() else token


def env_topic(namespace: str, env: str, channel: Channel) -> str:
    """The fully qualified topic of one env's channel, e.g. ``/trackshift/train/image``."""
    base = "" if namespace == "/" else check_name(namespace, "namespace")
    return f"{base}/{ros_name(env)}/{channel}"


@dataclass
class Mirror:
    """Turns an env's frames, events and commands into (channel, ROS 2 message) pairs.

    :param env: the env id mirrored.
    """

    env: str
    last_frame: int = -1
    last_command: int = -1
    counts: dict[str, int] = field(default_factory=dict)
    """Messages published per channel, and re-sends skipped."""

    def _count(self, name: str) -> None:
        self.counts[name] = self.counts.get(name, 0) + 1

    def on_frame(self, frame: Frame) -> list[tuple[Channel, Any]]:
        """A new frame's image and step; nothing for a re-send (a seq already seen)."""
        if frame.seq <= self.last_frame:
            self._count("resent_frames")
            return []
        self.last_frame = frame.seq
        self._count("image")
        self._count("step")
        return [("image", image_message(frame)), ("step", step_message(frame))]

    def on_event(self, event: SubtaskEvent) -> list[tuple[Channel, Any]]:
        """A sub-task event, as it came."""
        self._count("subtask")
        return [("subtask", subtask_message(event))]

    def on_command(self, command: Command) -> list[tuple[Channel, Any]]:
        """A new command's velocities; nothing for the answer to a re-sent frame."""
        if command.frame_seq <= self.last_command:
            self._count("resent_commands")
            return []
        self.last_command = command.frame_seq
        self._count("cmd_vel")
        return [("cmd_vel", twist_of_wheels(command.left, command.right))]
