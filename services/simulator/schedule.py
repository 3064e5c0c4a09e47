"""Sub-task schedules: an ordered list of (track, training steps, world overrides).

``paper`` is the study's schedule (straight -> zero -> slalom, 50,000 steps each, default scene). It
teaches one skill (a curve looks like drift to a 5.7 mm tall camera; docs/WORLD.md, "What the
paper's schedule tests: one skill"), so two more schedules change what the same image asks for:
``appearance`` changes the scene, ``crossed`` the motors. Schedules are data: ``parse_schedule``
reads plain dicts and lists from a config file and ``Schedule.to_data`` writes them back.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

from services.common.config_file import MAX_STEPS
from services.simulator.tracks import known_tracks, load_track
from services.simulator.world import apply_overrides, named_world

PAPER_STEPS = 50_000
"""Training steps per sub-task in the paper."""
SHIFT_STEPS = 30_000
"""Steps per sub-task of the continual-shift schedules (as in the measurements of docs/WORLD.md)."""


@dataclass(frozen=True)
class SubTask:
    """One phase of training."""

    track: str
    """Track name (see ``tracks.known_tracks``) or path to a track file."""
    steps: int
    """Training steps in this sub-task."""
    overrides: dict[str, Any] = field(default_factory=dict)
    """World fields replaced during this sub-task (scene, fidelity knobs, motor gains,
    crossed wheels); see ``world.apply_overrides``."""

    def to_data(self) -> dict[str, Any]:
        """Plain data (JSON/TOML friendly)."""
        data: dict[str, Any] = {"track": self.track, "steps": self.steps}
        if self.overrides:
            data["overrides"] = {
                k: list(v) if isinstance(v, tuple) else v for k, v in self.overrides.items()
            }
        return data


@dataclass(frozen=True)
class Schedule:
    """An ordered, validated list of sub-tasks."""

    name: str
    """Schedule name (``custom`` when parsed from a bare list)."""
    subtasks: tuple[SubTask, ...]
    """The sub-tasks in training order."""

    def __post_init__(self) -> None:
        validate(self)

    def __len__(self) -> int:
        return len(self.subtasks)

    def __iter__(self) -> Iterator[SubTask]:
        return iter(self.subtasks)

    def __getitem__(self, index: int) -> SubTask:
        return self.subtasks[index]

    @property
    def total_steps(self) -> int:
        """Training steps over all sub-tasks."""
        return sum(t.steps for t in self.subtasks)

    def with_steps(self, steps: int) -> Schedule:
        """The same schedule with every sub-task's step count replaced.

        :param steps: training steps per sub-task (> 0)
        """
        _check_steps(steps, "steps")
        return Schedule(self.name, tuple(dataclasses.replace(t, steps=steps) for t in self))

    def to_data(self) -> dict[str, Any]:
        """Plain data that :func:`parse_schedule` reads back into an equal schedule."""
        return {"name": self.name, "subtasks": [t.to_data() for t in self.subtasks]}


SUBTASK_KEYS = ("track", "steps", "overrides")
"""The keys of a sub-task."""


def _check_steps(steps: Any, where: str) -> int:
    if isinstance(steps, bool) or not isinstance(steps, int) or not 1 <= steps <= MAX_STEPS:
        raise ValueError(f"schedule {where}: expected an integer in 1..{MAX_STEPS}, got {steps!r}")
    return steps


def validate(schedule: Schedule) -> None:
    """Check every sub-task: known track, positive steps, valid overrides.

    :raises ValueError: naming the sub-task and the field, listing known names
    """
    if not schedule.subtasks:
        raise ValueError(f"schedule {schedule.name!r}: no sub-tasks")
    names = known_tracks()
    for i, task in enumerate(schedule.subtasks):
        where = f"{schedule.name!r} sub-task {i}"
        if not isinstance(task.track, str) or not task.track:
            raise ValueError(f"schedule {where}: track must be a name, got {task.track!r}")
        is_path = task.track.endswith(".json") or "/" in task.track
        if not is_path and task.track not in names:
            raise ValueError(
                f"schedule {where}: unknown track {task.track!r}; known tracks: {', '.join(names)}"
            )
        try:
            load_track(task.track)  # a track file, or a named one, must exist and parse
        except ValueError as exc:
            raise ValueError(f"schedule {where}: {exc}") from None
        _check_steps(task.steps, f"{where} steps")
        if not isinstance(task.overrides, Mapping):
            raise ValueError(f"schedule {where}: overrides must be a mapping")
        try:
            apply_overrides(named_world("default"), task.overrides)
        except ValueError as exc:
            raise ValueError(f"schedule {where}: {exc}") from None


def _named() -> dict[str, Schedule]:
    paper = Schedule(
        "paper", tuple(SubTask(t, PAPER_STEPS) for t in ("straight", "zero", "slalom"))
    )
    appearance = Schedule(
        "appearance",
        tuple(
            SubTask("straight", SHIFT_STEPS, {"scene": s})
            for s in ("default", "blue_grey", "inverted")
        ),
    )
    crossed = Schedule(
        "crossed",
        (
            SubTask("straight", SHIFT_STEPS, {}),
            SubTask("straight", SHIFT_STEPS, {"motor_gains": (1.0, 0.5)}),
            SubTask("straight", SHIFT_STEPS, {"crossed_wheels": True}),
        ),
    )
    return {s.name: s for s in (paper, appearance, crossed)}


SCHEDULE_NAMES: tuple[str, ...] = ("paper", "appearance", "crossed")
"""Names accepted by :func:`named_schedule`."""


def named_schedule(name: str) -> Schedule:
    """A named schedule: ``paper``, ``appearance`` or ``crossed``.

    :param name: schedule name
    :raises ValueError: unknown name, listing the known ones
    """
    schedules = _named()
    if name not in schedules:
        raise ValueError(f"unknown schedule {name!r}; known schedules: {', '.join(schedules)}")
    return schedules[name]


def _parse_subtask(item: Any, i: int) -> SubTask:
    if not isinstance(item, Mapping):
        raise ValueError(f"schedule sub-task {i}: expected a mapping, got {item!r}")
    unknown = sorted(str(k) for k in set(item) - set(SUBTASK_KEYS))
    if unknown:
        raise ValueError(
            f"schedule sub-task {i}: unknown field(s) {unknown}; known: {', '.join(SUBTASK_KEYS)}"
        )
    if "track" not in item:
        raise ValueError(f"schedule sub-task {i}: missing field 'track'")
    steps = _check_steps(item.get("steps", PAPER_STEPS), f"sub-task {i} steps")
    overrides = item.get("overrides", {})
    if not isinstance(overrides, Mapping):
        raise ValueError(f"schedule sub-task {i}: overrides must be a mapping, got {overrides!r}")
    # Normalise through the world's validation (e.g. motor_gains list -> tuple).
    checked = apply_overrides(named_world("default"), overrides)
    norm = {k: getattr(checked, k) for k in overrides}
    return SubTask(track=item["track"], steps=steps, overrides=norm)


def parse_schedule(data: Any) -> Schedule:
    """Read a schedule from plain data.

    Accepted forms: a schedule name (``"paper"``); a list of sub-task mappings
    (``[{"track": "straight", "steps": 1000, "overrides": {"scene": "inverted"}}, ...]``);
    or a mapping ``{"name": ..., "subtasks": [...]}``, or ``{"name": "paper", "steps": N}`` for a
    named schedule with every sub-task's steps replaced.

    :param data: the schedule as plain data
    :raises ValueError: naming the sub-task and field that is wrong
    """
    if isinstance(data, str):
        return named_schedule(data)
    if isinstance(data, Mapping):
        unknown = sorted(set(data) - {"name", "subtasks", "steps"})
        if unknown:
            raise ValueError(f"schedule: unknown field(s) {unknown}; known: name, subtasks, steps")
        name = data.get("name", "custom")
        if not isinstance(name, str) or not name:
            raise ValueError(f"schedule: name must be a non-empty string, got {name!r}")
        if "subtasks" in data:
            schedule = parse_schedule(data["subtasks"])
            schedule = Schedule(name, schedule.subtasks)
        else:
            schedule = named_schedule(name)
        if "steps" in data:
            schedule = schedule.with_steps(data["steps"])
        return schedule
    if isinstance(data, Sequence) and not isinstance(data, bytes):
        return Schedule("custom", tuple(_parse_subtask(item, i) for i, item in enumerate(data)))
    raise ValueError(f"schedule: expected a name, a list of sub-tasks or a mapping, got {data!r}")


def with_steps(schedule: Schedule, steps: int) -> Schedule:
    """``schedule`` with every sub-task's step count replaced (see :meth:`Schedule.with_steps`).

    :param schedule: the schedule
    :param steps: training steps per sub-task (> 0)
    """
    return schedule.with_steps(steps)
