"""The evaluator's state as plain data: a resumed evaluator holds exactly what it checkpointed."""

from __future__ import annotations

import logging
from pathlib import Path

from protocol.keys import Keys
from protocol.messages import SubtaskEvent
from services.common import statefile
from services.evaluator.metrics import PhaseStats
from services.evaluator.node import EvaluatorNode
from services.evaluator.plan import CellResult
from services.evaluator.settings import resolve
from tests.learner.test_act_first import frame_stream

# The evaluator believes only sub-task events that fit the schedule it resolves: this one.
DOC = {
    "experiment": {"run_id": "state", "preset": "qtable", "eval_steps": 50, "schedule": "two"},
    "schedules": {
        "two": {
            "subtasks": [
                {"track": "straight", "steps": 30, "overrides": {"motor_gains": [1.0, 0.5]}},
                {"track": "zero", "steps": 30, "overrides": {"motor_gains": [1.0, 0.5]}},
            ]
        }
    },
}


def node(run_dir: Path) -> EvaluatorNode:
    log = logging.getLogger("test.evaluator.state")
    return EvaluatorNode(None, Keys("state"), resolve(DOC), run_dir, log)  # type: ignore[arg-type]


def test_a_resumed_evaluator_holds_what_it_checkpointed(tmp_path: Path) -> None:
    a = node(tmp_path)
    for index, track in enumerate(("straight", "zero")):
        a._on_subtask_event(SubtaskEvent(env="train", kind="start", index=index, track=track,
                                         steps=30, overrides={"motor_gains": [1.0, 0.5]},
                                         at_step=30 * index, count=2))  # fmt: skip
    for frame in frame_stream(3, (30, 12))[:-2]:  # the last episode still open
        a._on_train_frame(frame)
    a.plan.add_policy(1, 4)
    done = a.plan.next()
    started = a.plan.next()  # started, not finished: runs again after the resume
    assert done is not None and started is not None
    a.plan.add_curve_point(2, 0, 10)  # waiting
    a.plan.record(
        done, CellResult(4, 50, PhaseStats(-1.25, 50, 3, 2), [0, 5, 45, 0, 0, 0, 0, 0, 0])
    )
    a.curve.append({"step": 10, "subtask": 0, "policy_version": 2, "reward_per_step": 0.1,
                    "sum_reward": 5.0, "steps": 50})  # fmt: skip
    a.eval_steps_done, a.eval_wall_s = 50, 1.5
    a._checkpoint()
    assert (tmp_path / statefile.EVALUATOR_FILE).is_file()

    b = node(tmp_path)
    assert b._resume()
    assert {i: s.to_data() for i, s in b.subtasks.items()} == {
        i: s.to_data() for i, s in a.subtasks.items()
    }
    assert b.subtasks[0].overrides == {"motor_gains": [1.0, 0.5]}
    assert b.train_episodes.to_data() == a.train_episodes.to_data()
    assert b.train_episodes.episodes and b.train_episodes._current is not None
    plan_a, plan_b = a.plan.to_data(), b.plan.to_data()
    assert plan_b.pop("started") == sorted(a.plan.done)  # restored(): unfinished ones again
    plan_a.pop("started")
    assert plan_b == plan_a
    assert b.plan.done[(done.row, done.column)].stats == PhaseStats(-1.25, 50, 3, 2)
    assert b.curve == a.curve and b.plan.curve == a.plan.curve and len(b.plan.curve) == 1
    assert (b.train_last_seq, b.train_steps, b.schedule_count, b.eval_steps_done,
            b.eval_wall_s) == (a.train_last_seq, a.train_steps, 2, 50, 1.5)  # fmt: skip
    assert b.train_wall_prior_s > 0 and b.train_order.next_seq == a.train_last_seq + 1
