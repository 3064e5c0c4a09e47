"""World configs, overrides, and the simulator's checks of a schedule's tracks and overrides."""

from __future__ import annotations

import pytest

from services.common.schedule import (
    SCHEDULE_NAMES,
    Schedule,
    SubTask,
    named_schedule,
    parse_schedule,
)
from services.simulator.schedule import normalise, validate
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


@pytest.mark.parametrize("name", SCHEDULE_NAMES)
def test_named_schedules_pass_the_world_checks_unchanged(name: str) -> None:
    schedule = named_schedule(name)
    validate(schedule)
    assert normalise(schedule) == schedule


def test_overrides_are_normalised_to_the_worlds_values_as_plain_data() -> None:
    given = parse_schedule(
        [{"track": "zero", "steps": 5,
          "overrides": {"motor_gains": [1, 0.5], "camera_noise": 8, "latency_steps": 2}}]
    )  # fmt: skip
    got = normalise(given).subtasks[0].overrides
    assert got == {"motor_gains": [1.0, 0.5], "camera_noise": 8.0, "latency_steps": 2}
    assert type(got["motor_gains"]) is list and type(got["camera_noise"]) is float
    assert given.subtasks[0].overrides["camera_noise"] == 8  # the parsed schedule keeps its data


@pytest.mark.parametrize(
    ("data", "match"),
    [
        ([{"track": "moon", "steps": 1}], "unknown track 'moon'; known tracks: slalom, straight"),
        ([{"track": "zero", "overrides": {"scene": "neon"}}], "known scenes"),
        ([{"track": "zero", "overrides": {"fog": 1}}], "known: latency_steps"),
        ([{"track": "zero", "overrides": {"motor_gains": [1]}}], "motor_gains"),
        ([{"track": "/nowhere/track.json", "steps": 3}], "does not exist"),
    ],
)
def test_unknown_tracks_and_bad_overrides_are_the_worlds_to_refuse(
    data: object, match: str
) -> None:
    schedule = parse_schedule(data)  # structure is fine
    with pytest.raises(ValueError, match=rf"schedule 'custom' sub-task 0: .*{match}"):
        validate(schedule)


def test_an_unknown_track_is_refused_only_by_the_world_check() -> None:
    schedule = Schedule("x", (SubTask("moon", 5),))
    with pytest.raises(ValueError, match="known tracks"):
        validate(schedule)
