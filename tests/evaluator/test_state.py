"""The evaluator's state as plain data: a resumed evaluator holds exactly what it checkpointed."""

from __future__ import annotations

from pathlib import Path

from protocol.keys import Keys
from protocol.messages import EvalResult
from services.common import statefile
from services.evaluator.settings import resolve
from tests.evaluator.fakes import FakeClock, Rig, announce, subtask_event
from tests.streams import frame_stream as train_stream

# The evaluator believes only sub-task events that fit the schedule it resolves: this one.
DOC = {
    "experiment": {"run_id": "state", "preset": "qtable", "eval_steps": 8, "schedule": "two"},
    "schedules": {
        "two": {
            "subtasks": [
                {"track": "straight", "steps": 30, "overrides": {"motor_gains": [1.0, 0.5]}},
                {"track": "zero", "steps": 30, "overrides": {"motor_gains": [1.0, 0.5]}},
            ]
        }
    },
    "evaluator": {"record": False, "curve_steps": 5},
}


def rig(run_dir: Path, clock: FakeClock) -> Rig:
    return Rig(resolve(DOC), run_dir, clock=clock, frame_time=0.25, keys=Keys("state"))


def test_a_resumed_evaluator_holds_what_it_checkpointed(tmp_path: Path) -> None:
    a = rig(tmp_path, FakeClock(100.0))
    core = a.core
    assert not core.start()
    facts = core.settings.schedule
    assert facts is not None
    for index in (0, 1):
        core.on_subtask_event(subtask_event(facts, "start", index))
    for frame in train_stream(3, (30, 12))[:-2]:  # the last episode still open
        core.on_frame("train", frame)
    a.serve(announce(0, 0, -1, "initial"))
    a.serve(announce(4, 30, 0, "subtask_end"))
    a.serve(announce(2, 10, 0, "periodic"))
    core.start_next()  # the curve point first
    a.pump()
    assert len(core.curve) == 1 and core.job is None
    core.start_next()  # then sub-task 0's own policy: done
    a.pump()
    assert list(core.plan.done) == [(1, 0)] and len(a.of_type(EvalResult)) == 1
    core.start_next()  # and one started, not finished: runs again after the resume
    a.pump(limit=3)
    assert core.job is not None and len(core.plan.started) == 2
    a.serve(announce(3, 20, 0, "periodic"))  # a curve point waiting
    core.checkpoint()
    assert (tmp_path / statefile.EVALUATOR_FILE).is_file()

    b = rig(tmp_path, FakeClock(500.0)).core
    assert b.start()
    assert {i: s.to_data() for i, s in b.subtasks.items()} == {
        i: s.to_data() for i, s in core.subtasks.items()
    }
    assert b.subtasks[0].overrides == {"motor_gains": [1.0, 0.5]}
    assert b.train_episodes.to_data() == core.train_episodes.to_data()
    assert b.train_episodes.episodes and b.train_episodes.to_data()["current"] is not None
    plan_a, plan_b = core.plan.to_data(), b.plan.to_data()
    assert plan_b.pop("started") == sorted(core.plan.done)  # restored(): unfinished ones again
    plan_a.pop("started")
    assert plan_b == plan_a
    assert b.plan.done[(1, 0)].stats == core.plan.done[(1, 0)].stats
    assert b.plan.done[(1, 0)].stats.steps == 8
    assert b.curve == core.curve and b.plan.curve == core.plan.curve and len(b.plan.curve) == 1
    assert (b.train_last_seq, b.train_steps, b.schedule_count, b.eval_steps_done,
            b.eval_wall_s) == (core.train_last_seq, core.train_steps, 2, 5 + 8,
                               core.eval_wall_s)  # fmt: skip
    assert b.eval_wall_s > 0 and b.train_wall_prior_s == a.clock.now - 100.0 > 0
    assert b.train_order.next_seq == core.train_last_seq + 1
    assert b.job is None
