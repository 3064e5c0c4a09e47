"""Schedules as data: the named ones, the parser's forms and structure checks, and how an
experiment document chooses its schedule and splits it among training envs."""

from __future__ import annotations

import json
from typing import Any

import pytest

from services.common.config_file import MAX_STEPS, ConfigError
from services.common.schedule import (
    SCHEDULE_NAMES,
    Schedule,
    SubTask,
    env_schedule,
    experiment_schedule,
    named_schedule,
    parse_schedule,
)


def test_named_schedules() -> None:
    paper = named_schedule("paper")
    assert [(t.track, t.steps, t.overrides) for t in paper] == [
        ("straight", 50_000, {}),
        ("zero", 50_000, {}),
        ("slalom", 50_000, {}),
    ]
    appearance = named_schedule("appearance")
    assert [t.track for t in appearance] == ["straight"] * 3
    assert [t.overrides["scene"] for t in appearance] == ["default", "blue_grey", "inverted"]
    crossed = named_schedule("crossed")
    assert [t.overrides for t in crossed] == [
        {},
        {"motor_gains": [1.0, 0.5]},
        {"crossed_wheels": True},
    ]
    revisit = named_schedule("revisit")
    inverted, crossed_wheels = {"scene": "inverted"}, {"crossed_wheels": True}
    assert [(t.track, t.steps) for t in revisit] == [("straight", 10_000)] * 6
    assert [t.overrides for t in revisit] == [{}, inverted, crossed_wheels] * 2
    # built afresh: a caller mutating one sub-task's overrides changes no other schedule
    revisit[0].overrides["scene"] = "blue_grey"
    assert named_schedule("revisit")[0].overrides == {} and revisit[3].overrides == {}
    with pytest.raises(ValueError, match="known schedules: paper, appearance, crossed, revisit"):
        named_schedule("mine")


@pytest.mark.parametrize("name", SCHEDULE_NAMES)
def test_round_trip_through_plain_data(name: str) -> None:
    schedule = named_schedule(name)
    data = json.loads(json.dumps(schedule.to_data()))
    assert parse_schedule(data) == schedule


def test_parse_forms_and_with_steps() -> None:
    assert parse_schedule("paper") == named_schedule("paper")
    short = parse_schedule({"name": "paper", "steps": 300})
    assert [t.steps for t in short] == [300] * 3 and short.total_steps == 900
    custom = parse_schedule(
        [{"track": "zero", "steps": 10, "overrides": {"scene": "red_beige"}}, {"track": "slalom"}]
    )
    assert custom.name == "custom" and len(custom) == 2 and custom[1].steps == 50_000


def test_overrides_are_kept_as_given_and_written_as_plain_data() -> None:
    # No world here: a name the simulator would refuse is its to refuse, not the parser's.
    given = {"motor_gains": [1, 0.5], "camera_noise": 8, "fog": "thick"}
    sub = parse_schedule([{"track": "moon", "steps": 3, "overrides": given}])[0]
    assert sub.track == "moon" and sub.overrides == given
    assert SubTask("zero", 3, {"motor_gains": (1.0, 0.5), "n": {"a": (1,)}}).to_data() == {
        "track": "zero",
        "steps": 3,
        "overrides": {"motor_gains": [1.0, 0.5], "n": {"a": [1]}},
    }


@pytest.mark.parametrize(
    ("data", "match"),
    [
        ([{"track": "zero", "steps": 0}], "steps"),
        ([{"track": "zero", "steps": True}], "steps"),
        ([{"track": "", "steps": 3}], "track must be a name"),
        ([{"track": 7, "steps": 3}], "track must be a name"),
        ([{"track": "zero", "speed": 1}], "unknown field"),
        ([{"steps": 3}], "missing field 'track'"),
        ([{"track": "zero", "overrides": [1, 2]}], "overrides must be a mapping"),
        ([{"track": "zero", "overrides": {1: 2}}], "override names must be strings"),
        ([], "no sub-tasks"),
        ({"name": "paper", "steps": -5}, rf"an integer in 1\.\.{MAX_STEPS}"),
        ({"name": "", "subtasks": [{"track": "zero"}]}, "name must be a non-empty string"),
        ({"name": "paper", "laps": 2}, "unknown field"),
        (42, "expected a name"),
    ],
)
def test_bad_structure_is_refused(data: object, match: str) -> None:
    with pytest.raises(ValueError, match=match):
        parse_schedule(data)


def test_the_constructor_checks_structure() -> None:
    with pytest.raises(ValueError, match="no sub-tasks"):
        Schedule("x", ())
    with pytest.raises(ValueError, match="sub-task 0 steps"):
        Schedule("x", (SubTask("zero", 0),))


# -- the experiment document ------------------------------------------------------------------


def doc(experiment: dict[str, Any], **sections: Any) -> dict[str, Any]:
    return {"experiment": experiment, **sections}


def test_the_document_names_lists_or_defines_its_schedule() -> None:
    assert experiment_schedule({}) == named_schedule("paper")
    assert experiment_schedule(doc({"schedule": "crossed"})) == named_schedule("crossed")
    listed = experiment_schedule(doc({"schedule": [{"track": "zero", "steps": 4}]}))
    assert listed == Schedule("custom", (SubTask("zero", 4),))
    mine = {"mine": {"subtasks": [{"track": "slalom", "steps": 6}]}}
    assert experiment_schedule(doc({"schedule": "mine"}, schedules=mine))[0].track == "slalom"
    bare = {"mine": [{"track": "zero", "steps": 6}]}
    assert experiment_schedule(doc({"schedule": "mine"}, schedules=bare))[0].track == "zero"


def test_train_steps_replace_every_sub_tasks_steps() -> None:
    schedule = experiment_schedule(doc({"schedule": "appearance", "train_steps": 12}))
    assert [t.steps for t in schedule] == [12] * 3
    with pytest.raises(ConfigError, match=r"\[experiment\]\.train_steps: an integer"):
        experiment_schedule(doc({"train_steps": 0}))


@pytest.mark.parametrize(
    ("document", "field"),
    [
        (doc({"schedule": "mine"}), "[experiment].schedule: unknown schedule 'mine'"),
        (doc({"schedule": 3}), "[experiment].schedule: a name or a list"),
        (doc({"schedule": [{"track": "zero", "steps": 0}]}), "[experiment].schedule: schedule"),
        # an unused user schedule is checked too
        (doc({}, schedules={"spare": [{"stepz": 1}]}), "[schedules.spare]: schedule sub-task 0"),
        (doc({}, schedules={"spare": {"subtask": []}}), "[schedules.spare].subtask: unknown key"),
        (doc({}, schedules={"spare": {}}), "[schedules.spare].subtasks: missing"),
        (doc({"train_steps": 3, "train_envs": 4}), "[experiment].train_envs: 4 envs leave"),
    ],
)
def test_a_bad_document_is_refused_naming_the_field(document: dict[str, Any], field: str) -> None:
    with pytest.raises(ConfigError) as info:
        experiment_schedule(document)
    assert str(info.value).startswith(field)


def test_each_env_runs_every_sub_task_for_its_share_of_the_steps() -> None:
    schedule = parse_schedule([{"track": "zero", "steps": 7}, {"track": "slalom", "steps": 4}])
    assert env_schedule(schedule, 1) is schedule
    split = env_schedule(schedule, 2)
    assert [(t.track, t.steps) for t in split] == [("zero", 3), ("slalom", 2)]
    assert split.name == schedule.name
