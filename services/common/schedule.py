"""Sub-task schedules as data: an ordered list of (track, training steps, world overrides).

``paper`` is the study's schedule (straight -> zero -> slalom, 50,000 steps each, default scene).
It teaches one skill (a curve looks like drift to a 5.7 mm tall camera; docs/WORLD.md, "What the
paper's schedule tests: one skill"), so more schedules change what the same image asks for:
``appearance`` changes the scene, ``crossed`` the motors, and ``revisit`` (the benchmark's) goes
through three real shifts twice.
``parse_schedule`` reads plain dicts and lists from a config file and ``Schedule.to_data`` writes
them back; :func:`experiment_schedule` resolves an experiment document's schedule.

Only structure is checked here, so that every service resolves the same schedule from the same
document. Whether a track exists and an override builds a world is the simulator's to say
(``services.simulator.schedule.validate``).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

from services.common.config_file import (
    MAX_STEPS,
    SCHEDULE_KEYS,
    ConfigError,
    check_keys,
    integer,
    section,
    train_envs,
)

PAPER_STEPS = 50_000
"""Training steps per sub-task in the paper."""
SHIFT_STEPS = 30_000
"""Steps per sub-task of the continual-shift schedules (as in the measurements of docs/WORLD.md)."""
REVISIT_STEPS = 10_000
"""Steps per sub-task of ``revisit``: the benchmark's phase length, fitted to its machine budget
(docs/RESULTS.md, "The continual-learning benchmark")."""
REVISIT_SETTINGS: tuple[dict[str, Any], ...] = (
    {},
    {"scene": "inverted"},
    {"crossed_wheels": True},
)
"""The settings ``revisit`` visits twice, in this order: each a real shift from the one before
(docs/WORLD.md, "Real shifts")."""


def plain(value: Any) -> Any:
    """``value`` as JSON-like data: tuples become lists, mappings dicts, at any depth (what a
    message or a config file carries, so two sides compare equal)."""
    if isinstance(value, Mapping):
        return {k: plain(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [plain(v) for v in value]
    return value


@dataclass(frozen=True)
class SubTask:
    """One phase of training."""

    track: str
    """Track name or path to a track file."""
    steps: int
    """Training steps in this sub-task."""
    overrides: dict[str, Any] = field(default_factory=dict)
    """World fields replaced during this sub-task (scene, fidelity knobs, motor gains, crossed
    wheels), as given; the simulator checks and normalises them."""

    def to_data(self) -> dict[str, Any]:
        """Plain data (JSON/TOML friendly); the overrides as sub-task events carry them."""
        data: dict[str, Any] = {"track": self.track, "steps": self.steps}
        if self.overrides:
            data["overrides"] = plain(self.overrides)
        return data


@dataclass(frozen=True)
class Schedule:
    """An ordered list of sub-tasks, checked for structure on construction."""

    name: str
    """Schedule name (``custom`` when parsed from a bare list)."""
    subtasks: tuple[SubTask, ...]
    """The sub-tasks in training order."""

    def __post_init__(self) -> None:
        _check_structure(self)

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


def _check_overrides(overrides: Any, where: str) -> None:
    if not isinstance(overrides, Mapping):
        raise ValueError(f"schedule {where}: overrides must be a mapping, got {overrides!r}")
    for key in overrides:
        if not isinstance(key, str):
            raise ValueError(f"schedule {where}: override names must be strings, got {key!r}")


def _check_structure(schedule: Schedule) -> None:
    """Sub-tasks present, each with a track name, steps in range and a mapping of overrides.

    :raises ValueError: naming the sub-task and the field.
    """
    if not schedule.subtasks:
        raise ValueError(f"schedule {schedule.name!r}: no sub-tasks")
    for i, task in enumerate(schedule.subtasks):
        where = f"{schedule.name!r} sub-task {i}"
        if not isinstance(task.track, str) or not task.track:
            raise ValueError(f"schedule {where}: track must be a name, got {task.track!r}")
        _check_steps(task.steps, f"{where} steps")
        _check_overrides(task.overrides, where)


def _named() -> dict[str, Schedule]:
    # Built afresh on each call: a caller may mutate a sub-task's overrides dict.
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
            SubTask("straight", SHIFT_STEPS, {"motor_gains": [1.0, 0.5]}),
            SubTask("straight", SHIFT_STEPS, {"crossed_wheels": True}),
        ),
    )
    revisit = Schedule(
        "revisit",
        tuple(SubTask("straight", REVISIT_STEPS, dict(ov)) for ov in REVISIT_SETTINGS * 2),
    )
    return {s.name: s for s in (paper, appearance, crossed, revisit)}


SCHEDULE_NAMES: tuple[str, ...] = ("paper", "appearance", "crossed", "revisit")
"""Names accepted by :func:`named_schedule`."""


def named_schedule(name: str) -> Schedule:
    """A named schedule: ``paper``, ``appearance``, ``crossed`` or ``revisit``.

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
    _check_overrides(overrides, f"sub-task {i}")
    return SubTask(track=item["track"], steps=steps, overrides=dict(overrides))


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


# -- the experiment document ------------------------------------------------------------------


def user_schedules(doc: Mapping[str, Any]) -> dict[str, Schedule]:
    """Every ``[schedules.NAME]`` of the file, parsed: a broken one is refused even when unused.

    :raises ConfigError: naming the table.
    """
    out = {}
    for name, entry in section(doc, "schedules").items():
        where = f"[schedules.{name}]"
        if isinstance(entry, dict):
            check_keys(entry, where, SCHEDULE_KEYS)
            if "subtasks" not in entry:
                raise ConfigError(f"{where}.subtasks: missing (a list of sub-tasks)")
            entry = entry["subtasks"]
        try:
            out[name] = parse_schedule(entry)
        except (ValueError, TypeError, KeyError) as exc:
            raise ConfigError(f"{where}: {exc}") from exc
    return out


def _chosen(spec: Any, user: Mapping[str, Schedule]) -> Schedule:
    try:
        if isinstance(spec, list | dict):
            return parse_schedule(spec)
        if isinstance(spec, str) and spec in user:
            return user[spec]
        if isinstance(spec, str):
            return named_schedule(spec)
    except (ValueError, TypeError, KeyError) as exc:
        raise ConfigError(f"[experiment].schedule: {exc}") from exc
    raise ConfigError(f"[experiment].schedule: a name or a list of sub-tasks, got {spec!r}")


def experiment_schedule(doc: Mapping[str, Any]) -> Schedule:
    """The document's schedule: ``[experiment].schedule`` (default ``paper``) as a name, a list
    of sub-tasks or a ``[schedules.NAME]`` of the file, with ``[experiment].train_steps``
    replacing every sub-task's steps; each of ``[experiment].train_envs`` envs must get at least
    one step of every sub-task.

    :raises ConfigError: naming the field.
    """
    exp = section(doc, "experiment")
    schedule = _chosen(exp.get("schedule", "paper"), user_schedules(doc))
    train_steps = exp.get("train_steps")
    if train_steps is not None:
        integer(train_steps, "[experiment].train_steps", 1, MAX_STEPS)
        schedule = schedule.with_steps(train_steps)
    n_envs = train_envs(doc)
    for i, sub in enumerate(schedule.subtasks):
        if env_steps(sub.steps, n_envs) < 1:
            raise ConfigError(
                f"[experiment].train_envs: {n_envs} envs leave sub-task {i} ({sub.track}) "
                f"less than one step each (its steps {sub.steps}, from [experiment].train_steps "
                "or the schedule, are divided among the envs)"
            )
    return schedule


def env_steps(steps: int, envs: int) -> int:
    """Steps of one sub-task in each of ``envs`` training envs: ``steps // envs``."""
    return steps // envs


def env_schedule(schedule: Schedule, envs: int) -> Schedule:
    """The schedule each of ``envs`` training envs runs: every sub-task for ``steps // envs``
    steps, so the envs together train about the schedule's steps (the schedule itself for one
    env)."""
    if envs == 1:
        return schedule
    subtasks = tuple(
        dataclasses.replace(sub, steps=env_steps(sub.steps, envs)) for sub in schedule.subtasks
    )
    return Schedule(schedule.name, subtasks)
