"""A ROS 2 robot as a run's training env: the simulator's side of the lockstep loop, on images.

The bridge takes the simulator's place for the env ``train`` (docs/PROTOCOL.md, section 7):
each frame is the robot's latest camera image, its deviation found and its reward computed
from that image as the simulator does (`services.simulator.camera.detect_left_edge` with the
scene's threshold and polarity, `services.simulator.reward.reward`), and the learner's command
for it becomes the robot's velocity command. A real robot cannot be stepped: the command is
held for `RobotSettings.action_period` seconds (the study's 0.2 s control step), and the first
image to arrive after that is the next frame. An episode ends when the line is lost (or after
`RobotSettings.episode_steps`); the robot is then stopped, and the first image after
`RobotSettings.reset_wait` seconds starts the next one: putting the robot back on the line is
the robot's business (its simulator's reset, or a person). The schedule's sub-tasks follow one
another as the simulator's do; their tracks and overrides are only reported (the world is
whatever the robot sees).

Transport-free: the node feeds it images, commands and the clock, and sends what it emits.
"""

from __future__ import annotations

import logging
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass
from typing import Literal

import numpy as np
from numpy.typing import NDArray

from protocol.keys import TRAIN_ENV
from protocol.messages import Command, Frame, SubtaskEvent
from services.common.schedule_facts import ExpectedSubtask
from services.simulator.camera import detect_left_edge
from services.simulator.reward import reward
from services.simulator.scenes import Scene

State = Literal["waiting", "answer", "acting", "reset", "done"]
"""Where the loop is: waiting to start, waiting for the pending frame's command, holding a
command, between episodes, or past the schedule's end."""


@dataclass(frozen=True)
class RobotSettings:
    """How the bridge runs a robot as the training env."""

    subtasks: tuple[ExpectedSubtask, ...]
    """The schedule, as the experiment document has it (the learner's own)."""
    scene: Scene
    """The line's and floor's appearance to the camera: the threshold and polarity the
    deviation is found with."""
    env: str = TRAIN_ENV
    """The env id the frames carry."""
    action_period: float = 0.2
    """Seconds a command is held before the next image becomes the next frame."""
    resend_after: float = 0.5
    """Seconds without the pending frame's command before the frame is sent again."""
    episode_steps: int = 0
    """Steps after which an episode is cut (truncated); 0: only a lost line ends one."""
    reset_wait: float = 0.0
    """Seconds between an episode's end and the image that starts the next one."""

    def __post_init__(self) -> None:
        if not self.subtasks:
            raise ValueError("the schedule has no sub-task")
        if not 0.0 <= self.action_period <= 60.0:
            raise ValueError(f"action period {self.action_period}: seconds in [0, 60]")
        if not 0.0 < self.resend_after <= 60.0:
            raise ValueError(f"resend_after {self.resend_after}: seconds in (0, 60]")
        if self.episode_steps < 0:
            raise ValueError(f"episode_steps {self.episode_steps}: >= 0 (0 for no limit)")
        if not 0.0 <= self.reset_wait <= 3600.0:
            raise ValueError(f"reset_wait {self.reset_wait}: seconds in [0, 3600]")


Out = (
    tuple[Literal["frame"], Frame]
    | tuple[Literal["event"], SubtaskEvent]
    | tuple[Literal["twist"], tuple[float, float]]
)
"""What the loop emits, in order: a frame for the learner, a sub-task event, or wheel speeds
(m/s, left and right) for the robot."""


class RobotLoop:
    """The lockstep loop over one robot.

    :param settings: the schedule, scene and timings.
    :param emit: called with each `Out`, in order; it must not block.
    :param log: where events worth a line go.
    """

    def __init__(
        self, settings: RobotSettings, emit: Callable[[Out], None], log: logging.Logger
    ) -> None:
        self.settings = settings
        self.emit = emit
        self.log = log
        self.state: State = "waiting"
        self.counts: Counter[str] = Counter()
        """Images taken, commands acted on, frames re-sent, commands dropped (by reason)."""
        self._image: NDArray[np.uint8] | None = None
        self._image_at = 0.0
        self._images = 0  # images received; a frame takes one newer than the last it used
        self._used = 0
        self._opened = 0.0
        self._seq = -1
        self._step = self._episode = self._episode_step = 0
        self._subtask = self._subtask_step = 0
        self._pending: Frame | None = None
        self._sent_at = 0.0
        self._action = -1
        self._act_seq = -1
        self._act_until = 0.0
        self._reset_from = 0.0

    @property
    def done(self) -> bool:
        """The schedule is over (``schedule_done`` emitted)."""
        return self.state == "done"

    @property
    def step(self) -> int:
        """Actions executed so far."""
        return self._step

    def on_image(self, image: NDArray[np.uint8], now: float) -> None:
        """A camera image, (5, 100, 3) uint8 RGB, arrived at ``now`` (monotonic seconds)."""
        self._image, self._image_at = image, now
        self._images += 1
        self.counts["images"] += 1

    def start(self, now: float) -> None:
        """The learner is there: the schedule starts with the next image."""
        if self.state == "waiting":
            self.state = "reset"
            self._opened = self._reset_from = now
            self._event("start", now)

    def on_command(self, command: Command, now: float) -> None:
        """A command for the env arrived: acted on when it answers the pending frame."""
        pending = self._pending
        if self.state == "answer" and pending is not None and command.frame_seq == pending.seq:
            self._action, self._act_seq = command.action, command.frame_seq
            self._act_until = now + self.settings.action_period
            self._used = self._images  # the next frame's image comes after the command
            self.state = "acting"
            self.counts["commands"] += 1
            self.emit(("twist", (command.left, command.right)))
        elif command.frame_seq == self._act_seq:
            self.counts["duplicate_command"] += 1  # a re-send's answer, already acted on
        else:
            self.counts["stale_command"] += 1

    def tick(self, now: float) -> None:
        """Let time pass: re-send an unanswered frame, end a held command, start an episode."""
        if self.state == "answer" and self._pending is not None:
            if now - self._sent_at >= self.settings.resend_after:
                self._sent_at = now
                self.counts["resent"] += 1
                self.emit(("frame", self._pending))
        elif self.state == "acting" and self._fresh(self._act_until):
            self._after_action(now)
        elif self.state == "reset" and self._fresh(self._reset_from):
            self._first_frame(now)

    # -- the steps ------------------------------------------------------------------------------
    def _fresh(self, since: float) -> bool:
        """An image came at or after ``since`` and no frame has used it yet."""
        return self._image is not None and self._image_at >= since and self._images > self._used

    def _take(self) -> NDArray[np.uint8]:
        assert self._image is not None
        self._used = self._images
        self.counts["frames"] += 1
        return self._image

    def _first_frame(self, now: float) -> None:
        self._episode_step = 0
        self._send(self._take(), 0.0, now, first=True)

    def _after_action(self, now: float) -> None:
        s = self.settings
        image = self._take()
        d = detect_left_edge(image, s.scene)
        r, lost = reward(d, self._action)
        self._step += 1
        self._episode_step += 1
        self._subtask_step += 1
        end = self._subtask_step >= s.subtasks[self._subtask].steps
        cut = end or (s.episode_steps > 0 and self._episode_step >= s.episode_steps)
        frame = self._send(
            image, r, now, deviation=d, terminated=lost, truncated=cut and not lost,
            subtask_end=end, applied=self._action,
        )  # fmt: skip
        if not frame.final:
            return
        self.emit(("twist", (0.0, 0.0)))  # stop the robot between episodes
        self._pending = None
        self._episode += 1
        self._reset_from = now + s.reset_wait
        self.state = "reset"
        if lost:
            self.log.info("episode %d: line lost at step %d", self._episode - 1, self._step)
        if end:
            self._event("end", now)
            if self._subtask + 1 < len(s.subtasks):
                self._subtask += 1
                self._subtask_step = 0
                self._event("start", now)
            else:  # as the simulator's: the last sub-task's fields
                self._event("schedule_done", now)
                self.state = "done"

    def _send(
        self,
        image: NDArray[np.uint8],
        r: float,
        now: float,
        *,
        first: bool = False,
        deviation: float | None = None,
        terminated: bool = False,
        truncated: bool = False,
        subtask_end: bool = False,
        applied: int | None = None,
    ) -> Frame:
        if first:
            deviation = detect_left_edge(image, self.settings.scene)
        self._seq += 1
        frame = Frame(
            env=self.settings.env, seq=self._seq, step=self._step, subtask=self._subtask,
            episode=self._episode, episode_step=self._episode_step, image=image, reward=r,
            terminated=terminated, truncated=truncated, first=first, subtask_end=subtask_end,
            deviation=deviation, pose=(0.0, 0.0, 0.0), progress=0.0,
            sim_time=max(0.0, now - self._opened), applied_action=applied,
        )  # fmt: skip
        self.emit(("frame", frame))
        if not frame.final:
            self._pending, self._sent_at = frame, now
            self.state = "answer"
        return frame

    def _event(self, kind: Literal["start", "end", "schedule_done"], now: float) -> None:
        del now
        subtasks = self.settings.subtasks
        sub = subtasks[self._subtask]
        self.emit(
            (
                "event",
                SubtaskEvent(
                    env=self.settings.env, kind=kind, index=self._subtask, track=sub.track,
                    steps=sub.steps, overrides=dict(sub.overrides), at_step=self._step,
                    count=len(subtasks),
                ),
            )
        )  # fmt: skip
