"""The training curve: reward per step and line losses over windows of training steps, per
sub-task, against windows computed by hand, and through a checkpoint and resume."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import pytest

from protocol.messages import Frame
from services.common import statefile
from services.evaluator.metrics import TrainCurve
from services.evaluator.settings import resolve
from tests.evaluator.fakes import Rig, announce, feed_train_frame, subtask_event
from tests.evaluator.test_metrics import stream
from tests.streams import frame_stream

SEED = 9
STEPS = (30, 12)
WINDOW = 7
DOC = {
    "experiment": {"run_id": "curve", "preset": "qtable", "seed": SEED, "eval_steps": 4,
                   "schedule": "here"},
    "schedules": {"here": {"subtasks": [{"track": "straight", "steps": STEPS[0]},
                                        {"track": "zero", "steps": STEPS[1]}]}},
    "evaluator": {"record": False, "curve_steps": 0, "matrix": False, "curve_window": WINDOW},
}  # fmt: skip


def test_windows_of_a_hand_made_stream() -> None:
    # Steps: 0.5, 0.25, -1 (line lost), then after a reset 0.5 (cut by the phase's end).
    two = TrainCurve(2)
    three = TrainCurve(3)
    for f in stream():
        two.add(f)
        three.add(f)
    assert two.as_list() == two.points == [[2, 0.375, 0], [4, -0.25, 1]]
    assert three.as_list() == [[3, pytest.approx(-0.25 / 3), 1], [4, 0.5, 0]]
    assert len(three.points) == 1  # the last window is still open, and counted with its length


def by_hand(frames: list[Frame], subtask: int) -> list[list[Any]]:
    """Windows of WINDOW steps of one sub-task's frames, summed here from scratch."""
    steps = [f for f in frames if f.subtask == subtask and not f.first]
    out = []
    for start in range(0, len(steps), WINDOW):
        chunk = steps[start : start + WINDOW]
        total = 0.0
        for f in chunk:
            total += f.reward
        out.append([start + len(chunk), total / len(chunk), sum(f.terminated for f in chunk)])
    return out


def feed(rig: Rig, frames: list[Frame], started: set[int]) -> None:
    for frame in frames:
        feed_train_frame(rig.core, frame, started)


def finish(rig: Rig) -> list[list[list[Any]]]:
    core = rig.core
    facts = core.settings.schedule
    assert facts is not None
    core.on_subtask_event(subtask_event(facts, "schedule_done"))
    rig.serve(announce(0, 0, -1, "initial"))
    for i in range(len(STEPS)):
        rig.serve(announce(i + 1, facts.end_step(i), i, "subtask_end"))
    rig.run_evaluations()
    results = json.loads(Path(core.finish()).read_text())
    assert results["train_curve_window"] == WINDOW
    curve: list[list[list[Any]]] = results["train_curve"]
    return curve


def test_the_results_curve_is_the_hand_computed_windows(tmp_path: Path) -> None:
    frames = frame_stream(SEED, STEPS)
    rig = Rig(resolve(DOC), tmp_path)
    rig.core.start()
    feed(rig, frames, set())
    curve = finish(rig)
    assert curve == [by_hand(frames, 0), by_hand(frames, 1)]
    assert [[p[0] for p in sub] for sub in curve] == [[7, 14, 21, 28, 30], [7, 12]]
    assert sum(p[2] for sub in curve for p in sub) > 0  # the stream does lose the line


def test_the_curve_survives_a_resume_in_the_middle_of_a_window(tmp_path: Path) -> None:
    frames = frame_stream(SEED, STEPS)
    cut = next(i for i, f in enumerate(frames) if f.step == 10 and not f.first)
    a = Rig(resolve(DOC), tmp_path)
    a.core.start()
    started: set[int] = set()
    feed(a, frames[: cut + 1], started)
    assert a.core.subtasks[0].curve.current.steps == 3  # window 2 half filled
    a.core.checkpoint()

    b = Rig(resolve(DOC), tmp_path)
    assert b.core.start()
    assert b.core.subtasks[0].curve.to_data() == a.core.subtasks[0].curve.to_data()
    feed(b, frames[cut + 1 :], started)
    assert finish(b) == [by_hand(frames, 0), by_hand(frames, 1)]


def test_a_state_file_of_other_windows_is_refused(tmp_path: Path) -> None:
    a = Rig(resolve(DOC), tmp_path)
    a.core.start()
    feed(a, frame_stream(SEED, STEPS)[:5], set())
    a.core.checkpoint()
    other = {**DOC, "evaluator": {**DOC["evaluator"], "curve_window": 8}}
    with pytest.raises(statefile.StateFileError, match="windows of 7 steps, this evaluator's 8"):
        Rig(resolve(other), tmp_path).core.start()


@pytest.mark.parametrize(
    ("change", "says"),
    [
        ({"window": 0}, "at least 1"),
        ({"points": [[3, 0.1, 0]]}, "do not follow"),
        ({"points": [[2, 1, 0]]}, "train_curve.points"),
        ({"current": {"sum_reward": 0.0, "steps": 2, "episodes": 0, "terminations": 0}},
         "2 steps in a window of 2"),
    ],
)  # fmt: skip
def test_a_malformed_curve_is_refused(change: dict[str, Any], says: str) -> None:
    curve = TrainCurve(2)
    for f in stream():
        curve.add(f)
    with pytest.raises(ValueError, match=says):
        TrainCurve.from_data({**curve.to_data(), **change})
