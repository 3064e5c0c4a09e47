"""The robot stand-in's lockstep loop (trackshift.ros2.robot), on a clock the test moves."""

from __future__ import annotations

import logging

import numpy as np
import pytest

from protocol.actions import NO_MOVEMENT
from protocol.messages import Command, Frame, SubtaskEvent
from services.common.schedule_facts import ExpectedSubtask
from services.simulator.scenes import get_scene
from trackshift.ros2.robot import Out, RobotLoop, RobotSettings

LOG = logging.getLogger("test")


def line_image(left: int = 40, width: int = 17) -> np.ndarray:
    img = np.full((5, 100, 3), 220, dtype=np.uint8)
    img[:, left : left + width] = 30
    return img


def no_line() -> np.ndarray:
    return np.full((5, 100, 3), 220, dtype=np.uint8)


class Harness:
    def __init__(self, steps: tuple[int, ...] = (3, 2), **kw: object) -> None:
        subtasks = tuple(
            ExpectedSubtask("straight", n, {"scene": "default"} if i else {})
            for i, n in enumerate(steps)
        )
        self.out: list[Out] = []
        settings = RobotSettings(subtasks=subtasks, scene=get_scene("default"), **kw)  # type: ignore[arg-type]
        self.loop = RobotLoop(settings, self.out.append, LOG)
        self.now = 0.0

    def take(self) -> list[Out]:
        out, self.out[:] = list(self.out), []
        return out

    def image(self, img: np.ndarray | None = None, advance: float = 0.0) -> list[Out]:
        self.now += advance
        self.loop.on_image(line_image() if img is None else img, self.now)
        self.loop.tick(self.now)
        return self.take()

    def command(self, seq: int, action: int = 2) -> list[Out]:
        self.loop.on_command(Command.of("train", seq, action, 0), self.now)
        return self.take()

    def step(self, seq: int, img: np.ndarray | None = None, action: int = 2) -> list[Out]:
        """Answer frame ``seq``, hold for the action period, and see the next image."""
        self.command(seq, action)
        return self.image(img, advance=0.2)


def frames(out: list[Out]) -> list[Frame]:
    return [m for kind, m in out if kind == "frame"]  # type: ignore[misc]


def events(out: list[Out]) -> list[tuple[str, int]]:
    return [(m.kind, m.index) for kind, m in out if isinstance(m, SubtaskEvent)]


def test_the_schedule_starts_with_the_learner_and_the_first_image() -> None:
    h = Harness()
    assert h.image() == []  # no learner yet
    h.loop.start(h.now)
    assert events(h.take()) == [("start", 0)]
    [first] = frames(h.image())
    assert (first.seq, first.step, first.first, first.reward, first.deviation) == (
        0,
        0,
        True,
        0.0,
        40.0,
    )
    assert first.applied_action is None and h.loop.state == "answer"


def test_a_command_becomes_wheel_speeds_and_the_next_image_after_its_period_the_next_frame() -> (
    None
):
    h = Harness()
    h.loop.start(h.now)
    h.image()
    h.take()
    assert h.command(0, action=5) == [("twist", (0.05, 0.1))]
    h.now += 0.1
    h.loop.on_image(line_image(), h.now)
    h.loop.tick(h.now)
    assert h.take() == []  # still holding the command
    h.now += 0.1
    h.loop.tick(h.now)
    # The image that came while holding is not taken: the next frame shows the command's effect.
    assert h.take() == []
    [f] = frames(h.image(line_image(left=45), advance=0.01))
    # The simulator's reward of the deviation found in the image: 0.5 - |(45 - 50) / 50|.
    assert (f.seq, f.step, f.deviation, f.applied_action) == (1, 1, 45.0, 5)
    assert f.reward == pytest.approx(0.4)


def test_an_unanswered_frame_is_sent_again_unchanged_and_its_late_answer_acted_on_once() -> None:
    h = Harness()
    h.loop.start(h.now)
    [first] = frames(h.image())
    h.now += 0.5
    h.loop.tick(h.now)
    [again] = frames(h.take())
    assert again is first
    assert h.command(0) == [("twist", (0.1, 0.1))]
    assert h.command(0) == []  # the answer to the re-send: already acted on
    assert h.command(7) == []  # not the pending frame's
    assert h.loop.counts["duplicate_command"] == 1 and h.loop.counts["stale_command"] == 1


def test_a_lost_line_ends_the_episode_stops_the_robot_and_the_next_image_starts_another() -> None:
    h = Harness(steps=(10,), reset_wait=1.0)
    h.loop.start(h.now)
    h.image()
    out = h.step(0, img=no_line())
    [lost] = frames(out)
    assert (lost.terminated, lost.reward, lost.deviation) == (True, -1.0, None)
    assert out[-1] == ("twist", (0.0, 0.0))
    assert h.image(advance=0.5) == []  # the robot's reset takes reset_wait
    [first] = frames(h.image(advance=0.6))
    assert (first.first, first.episode, first.episode_step, first.step) == (True, 1, 0, 1)


def test_no_movement_is_punished_but_not_terminal() -> None:
    h = Harness()
    h.loop.start(h.now)
    h.image()
    [f] = frames(h.step(0, action=NO_MOVEMENT))
    assert (f.reward, f.terminated) == (-1.0, False)


def test_sub_tasks_follow_one_another_as_the_simulators_do() -> None:
    h = Harness(steps=(2, 1))
    h.loop.start(h.now)
    h.take()
    seq = frames(h.image())[0].seq
    out = h.step(seq)
    out = h.step(frames(out)[0].seq)
    [end] = frames(out)
    assert (end.subtask_end, end.truncated, end.terminated, end.subtask) == (True, True, False, 0)
    assert events(out) == [("end", 0), ("start", 1)]
    [first] = frames(h.image())
    assert (first.first, first.subtask, first.episode, first.step) == (True, 1, 1, 2)
    out = h.step(first.seq)
    assert events(out) == [("end", 1), ("schedule_done", 1)]
    done = [m for kind, m in out if isinstance(m, SubtaskEvent)][-1]
    assert (done.track, done.steps, done.overrides, done.count, done.at_step) == (
        "straight",
        1,
        {"scene": "default"},
        2,
        3,
    )
    assert h.loop.done and h.image() == []


def test_episode_steps_cut_an_episode_short() -> None:
    h = Harness(steps=(10,), episode_steps=2)
    h.loop.start(h.now)
    f = frames(h.image())[0]
    f = frames(h.step(f.seq))[0]
    [cut] = frames(h.step(f.seq))
    assert (cut.truncated, cut.terminated, cut.subtask_end, cut.episode_step) == (
        True,
        False,
        False,
        2,
    )


@pytest.mark.parametrize(
    ("kw", "match"),
    [
        ({"action_period": -1.0}, "action period"),
        ({"resend_after": 0.0}, "resend_after"),
        ({"episode_steps": -1}, "episode_steps"),
        ({"reset_wait": -0.5}, "reset_wait"),
    ],
)
def test_bad_settings_are_refused(kw: dict[str, object], match: str) -> None:
    with pytest.raises(ValueError, match=match):
        Harness(**kw)
    with pytest.raises(ValueError, match="no sub-task"):
        RobotSettings(subtasks=(), scene=get_scene("default"))
