"""World configs, overrides and sub-task schedules."""

from __future__ import annotations

import json

import pytest

from services.simulator.schedule import (
    Schedule,
    SubTask,
    named_schedule,
    parse_schedule,
    with_steps,
)
from services.simulator.world import WorldConfig, apply_overrides, named_world


def test_named_worlds() -> None:
    default, ideal = named_world("default"), named_world("ideal")
    assert default == WorldConfig()
    assert (default.latency_steps, default.motor_time_constant) == (1, 0.1)
    assert (default.wheel_noise, default.wheel_bias, default.camera_noise) == (0.1, 0.05, 8.0)
    assert (ideal.latency_steps, ideal.motor_time_constant, ideal.wheel_noise) == (0, 0.0, 0.0)
    assert (ideal.wheel_bias, ideal.camera_noise) == (0.0, 0.0)
    with pytest.raises(ValueError, match="known worlds: default, ideal"):
        named_world("realistic")


def test_overrides_validate() -> None:
    w = apply_overrides(named_world("default"), {"scene": "blue_grey", "motor_gains": [1, 0.5]})
    assert w.scene == "blue_grey" and w.motor_gains == (1.0, 0.5)
    with pytest.raises(ValueError, match=r"unknown world override.*'speed'.*known: latency_steps"):
        apply_overrides(w, {"speed": 2})
    with pytest.raises(ValueError, match=r"unknown scene 'neon'.*known scenes: default, blue_grey"):
        apply_overrides(w, {"scene": "neon"})
    for bad in (
        {"latency_steps": -1},
        {"latency_steps": 1.5},
        {"substeps": 0},
        {"camera_noise": -1},
        {"wheel_noise": float("nan")},
        {"motor_gains": [1]},
        {"crossed_wheels": "yes"},
        {"wheel_bias": 1.0},
    ):
        key = next(iter(bad))
        with pytest.raises(ValueError, match=key):
            apply_overrides(w, bad)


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
        {"motor_gains": (1.0, 0.5)},
        {"crossed_wheels": True},
    ]
    with pytest.raises(ValueError, match="known schedules: paper, appearance, crossed"):
        named_schedule("mine")


@pytest.mark.parametrize("name", ["paper", "appearance", "crossed"])
def test_round_trip_through_plain_data(name: str) -> None:
    schedule = named_schedule(name)
    data = json.loads(json.dumps(schedule.to_data()))
    assert parse_schedule(data) == schedule


def test_parse_forms_and_with_steps() -> None:
    assert parse_schedule("paper") == named_schedule("paper")
    short = parse_schedule({"name": "paper", "steps": 300})
    assert [t.steps for t in short] == [300] * 3 and short.total_steps == 900
    assert with_steps(named_schedule("crossed"), 7) == named_schedule("crossed").with_steps(7)
    custom = parse_schedule(
        [{"track": "zero", "steps": 10, "overrides": {"scene": "red_beige"}}, {"track": "slalom"}]
    )
    assert custom.name == "custom" and len(custom) == 2 and custom[1].steps == 50_000


@pytest.mark.parametrize(
    ("data", "match"),
    [
        ([{"track": "moon", "steps": 1}], "unknown track 'moon'; known tracks: slalom, straight"),
        ([{"track": "zero", "steps": 0}], "steps"),
        ([{"track": "zero", "overrides": {"scene": "neon"}}], "known scenes"),
        ([{"track": "zero", "overrides": {"fog": 1}}], "known: latency_steps"),
        ([{"track": "zero", "speed": 1}], "unknown field"),
        ([{"steps": 3}], "missing field 'track'"),
        ([{"track": "/nowhere/track.json", "steps": 3}], "does not exist"),
        ([], "no sub-tasks"),
        ({"name": "paper", "steps": -5}, r"an integer in 1\.\.1000000000"),
        (42, "expected a name"),
    ],
)
def test_bad_schedules_are_refused(data: object, match: str) -> None:
    with pytest.raises(ValueError, match=match):
        parse_schedule(data)


def test_schedule_constructor_validates() -> None:
    with pytest.raises(ValueError, match="known tracks"):
        Schedule("x", (SubTask("moon", 5),))
