"""The in-process runner's train-only mode: the simulator's and the learner's cores to the
schedule's end, learning exactly what the run with the evaluator learns."""

from __future__ import annotations

import logging
from pathlib import Path
from typing import Any

from protocol.messages import Command, EvalResult, Frame, Message, RunDone
from services.common.config_file import check_document
from trackshift.experiment import resolve_experiment
from trackshift.run.inproc import InProcessRun

STEPS = (30, 20)
"""Steps of the two sub-tasks (both on the straight: one floor to render)."""


def make_run(
    run_dir: Path | None, *, evaluate: bool, seen: list[Message], preset: str = "qtable"
) -> InProcessRun:
    """A two-sub-task run of ``preset`` whose messages are appended to ``seen``."""
    doc: dict[str, Any] = {
        "experiment": {"run_id": "trainonly", "preset": preset, "seed": 4, "eval_steps": 5,
                       "schedule": "here"},
        "schedules": {"here": {"subtasks": [{"track": "straight", "steps": n} for n in STEPS]}},
        "evaluator": {"record": False, "curve_steps": 0, "matrix": False},
    }  # fmt: skip
    exp = resolve_experiment(check_document(doc))
    log = logging.getLogger("test.inproc")
    return InProcessRun(exp, run_dir, 1000, log, evaluate=evaluate, watch=seen.append)


def train_frames(seen: list[Message]) -> list[Frame]:
    return [m for m in seen if isinstance(m, Frame) and m.env == "train"]


def test_train_only_ends_with_the_schedule_without_evaluating(tmp_path: Path) -> None:
    seen: list[Message] = []
    run = make_run(tmp_path, evaluate=False, seen=seen)
    assert run.run() == ""
    assert run.evaluator is None
    assert run.learner.step == sum(STEPS) and not run.learner.mid_step
    # The untrained policy and one per sub-task's end, as with the evaluator.
    assert sorted(run.learner.snapshots) == [0, 1, 2]
    assert not (tmp_path / "results.json").exists()
    assert not any(isinstance(m, EvalResult | RunDone) for m in seen)
    assert {m.env for m in seen if isinstance(m, Command)} == {"train"}
    assert sum(not f.first for f in train_frames(seen)) == sum(STEPS)
    assert (tmp_path / "stats" / "learner.json").exists()


def test_train_only_learns_what_the_evaluated_run_learns() -> None:
    alone: list[Message] = []
    evaluated: list[Message] = []
    a = make_run(None, evaluate=False, seen=alone)
    b = make_run(None, evaluate=True, seen=evaluated)
    a.run()
    b.run()
    assert b.evaluator is not None and b.evaluator.finished
    assert train_frames(alone) == train_frames(evaluated)
    assert a.learner.snapshots == b.learner.snapshots
