"""The evaluator refuses sub-task events, announcements and snapshots that contradict the
schedule it resolved from the experiment document."""

from __future__ import annotations

import dataclasses
from typing import Any

import pytest

from protocol.messages import PolicyAnnounce, PolicySnapshot, SubtaskEvent
from services.common.schedule_facts import schedule_facts
from services.evaluator.consistency import (
    check_announce,
    check_event,
    snapshot_fits_cell,
    snapshot_matches,
    snapshot_problem,
)
from services.evaluator.plan import Cell
from services.evaluator.settings import resolve
from tests.evaluator.fakes import qtable_snapshot

DOC: dict[str, Any] = {"experiment": {"train_steps": 300, "seed": 1}}
FACTS = schedule_facts(DOC)


def event(kind: str, index: int, **kw: Any) -> SubtaskEvent:
    tracks = ("straight", "zero", "slalom")
    at = 300 * index + 300 * (kind != "start")
    fields: dict[str, Any] = {"env": "train", "kind": kind, "index": index,
                              "track": tracks[index], "steps": 300, "overrides": {},
                              "at_step": at, "count": 3}  # fmt: skip
    if "index_" in kw:  # an index the schedule does not have
        kw["index"] = kw.pop("index_")
    fields.update(kw)
    return SubtaskEvent(**fields)


def ann(version: int, step: int, subtask: int, reason: str = "subtask_end") -> PolicyAnnounce:
    return PolicyAnnounce(version=version, kind="qtable", step=step, subtask=subtask,
                          reason=reason)  # fmt: skip


def test_the_settings_carry_the_schedule_as_the_simulator_runs_it() -> None:
    facts = resolve(DOC).schedule
    assert facts is not None and facts.count == 3
    assert [s.track for s in facts.subtasks] == ["straight", "zero", "slalom"]
    assert [facts.end_step(i) for i in range(3)] == [300, 600, 900]
    split = schedule_facts({"experiment": {"train_steps": 300, "train_envs": 2}})
    assert [s.steps for s in split.subtasks] == [150] * 3  # each env's share
    assert split.end_step(0) == 300 and split.start_step(1) == 150


def test_the_real_events_fit() -> None:
    for i in range(3):
        assert check_event(FACTS, event("start", i)) is None
        assert check_event(FACTS, event("end", i)) is None
    assert check_event(FACTS, event("schedule_done", 2, at_step=900)) is None


@pytest.mark.parametrize(
    "forged",
    [
        {"track": "slalom"},
        {"steps": 50},
        {"overrides": {"scene": "inverted"}},
        {"count": 1},
        {"index_": 5},
        {"at_step": 7},
        {"env": "train-1"},
    ],
)
def test_a_contradicting_event_is_refused(forged: dict[str, Any]) -> None:
    assert check_event(FACTS, event("start", 1, **forged)) is not None


def test_a_schedule_done_before_the_end_is_refused() -> None:
    assert check_event(FACTS, event("schedule_done", 2, at_step=300)) is not None


def test_overrides_compare_as_data() -> None:
    facts = schedule_facts({"experiment": {"schedule": "crossed", "train_steps": 10}})
    start = SubtaskEvent(env="train", kind="start", index=1, track="straight", steps=10,
                         overrides={"motor_gains": [1.0, 0.5]}, at_step=10, count=3)  # fmt: skip
    assert check_event(facts, start) is None


def test_announcements_against_the_schedule_and_earlier_ones() -> None:
    assert check_announce(FACTS, ann(0, 0, -1, "initial"), {}) is None
    assert check_announce(FACTS, ann(1, 300, 0), {0: 0}) is None
    # the untrained policy passed off as sub-task 0's
    assert check_announce(FACTS, ann(0, 0, 0), {0: 0}) is not None
    assert check_announce(FACTS, ann(3, 0, -1, "initial"), {}) is not None
    assert check_announce(FACTS, ann(1, 300, 3), {}) is not None
    # a second, different policy for sub-task 0
    assert check_announce(FACTS, ann(2, 300, 0), {0: 0, 1: 1}) is not None
    assert check_announce(FACTS, ann(5, 450, 1, "periodic"), {}) is None
    assert check_announce(FACTS, ann(5, 50, 1, "periodic"), {}) is not None
    assert check_announce(FACTS, ann(5, 900, 2, "final"), {}) is not None


def snap(version: int, step: int, subtask: int, reason: str) -> PolicySnapshot:
    return qtable_snapshot(ann(version, step, subtask, reason))


def test_a_snapshot_must_be_the_one_announced_and_fit_its_cell() -> None:
    assert snapshot_matches(ann(1, 300, 0), snap(1, 300, 0, "subtask_end"))
    assert not snapshot_matches(ann(1, 300, 0), snap(1, 301, 0, "subtask_end"))
    assert not snapshot_matches(ann(1, 300, 0), snap(1, 300, 0, "periodic"))
    assert snapshot_fits_cell(Cell(1, 1, 2, 50), snap(1, 300, 0, "subtask_end"))
    assert not snapshot_fits_cell(Cell(2, 1, 2, 50), snap(1, 300, 0, "subtask_end"))
    assert snapshot_fits_cell(Cell(0, 0, 1, 50), snap(0, 0, -1, "initial"))
    assert not snapshot_fits_cell(Cell(1, 0, 1, 50), snap(0, 0, -1, "initial"))
    assert snapshot_fits_cell(Cell(-1, 4, 1, 50, 450), snap(4, 450, 1, "periodic"))


def test_a_snapshot_whose_weights_do_not_rebuild_is_not_the_one_announced() -> None:
    real = snap(1, 300, 0, "subtask_end")
    assert snapshot_problem(ann(1, 300, 0), real) is None
    truncated = dataclasses.replace(real, weights=real.weights[:-1])
    problem = snapshot_problem(ann(1, 300, 0), truncated)
    assert problem is not None and "does not rebuild" in problem and "weights" in problem
    old = dataclasses.replace(real, metadata={**real.metadata, "format": 1})
    problem = snapshot_problem(ann(1, 300, 0), old)
    assert problem is not None and "snapshot format 1" in problem
    assert not snapshot_matches(ann(1, 300, 0), truncated)
    other = snapshot_problem(ann(1, 300, 0), snap(1, 301, 0, "subtask_end"))
    assert other is not None and "announcement" in other
