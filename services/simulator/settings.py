"""The simulator's part of the experiment file: world, schedule, seed, clock mode.

Pure logic: turns the document into the phases the node runs, and refuses a bad schedule, track,
scene or override before any process starts (``trackshift up`` calls :func:`resolve`).
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Any

from services.common.config_file import (
    MAX_STEPS,
    SCHEDULE_KEYS,
    ConfigError,
    check_keys,
    checkpoint_every,
    integer,
    section,
    seed_of,
    sim_processes,
    train_envs,
)
from services.simulator.schedule import Schedule, SubTask, named_schedule, parse_schedule
from services.simulator.world import WorldConfig, apply_overrides, named_world


@dataclass(frozen=True)
class SimSettings:
    """What the simulator service needs to run an experiment."""

    seed: int
    """Base seed; each phase's world is seeded from it and the phase index."""
    world_name: str
    """Named world (``default`` or ``ideal``) before overrides."""
    world: WorldConfig
    """The world after the ``[world]`` overrides; sub-task overrides apply on top."""
    schedule: Schedule
    """The training sub-tasks in order."""
    realtime: bool
    """Tick at 5 Hz on the wall clock instead of stepping on each command (lockstep)."""
    resend_after: float
    """Lockstep: seconds without a command after which the pending frame is published again."""
    checkpoint_every: int = 5000
    """Training steps between checkpoints of the training env (crash recovery)."""
    train_envs: int = 1
    """Training env instances (``[experiment].train_envs``), ids ``train_env_id(0..N-1)``; each
    runs the whole schedule with every sub-task's steps divided by N (:meth:`env_schedule`).
    More than one: lockstep only, and no crash recovery of the training envs."""
    sim_processes: int = 1
    """Simulator processes (shards) the training envs are spread over
    (``[experiment].sim_processes``, 1..train_envs): shard k serves envs i with i % P == k."""
    shard: int = 0
    """This process's shard (the ``--shard`` flag, 0..sim_processes-1). Shard 0 also serves the
    evaluator's envs (the control queryable); the others serve only their training envs."""

    def env_schedule(self) -> Schedule:
        """The schedule each training env runs: every sub-task for ``steps // train_envs``
        steps, so the envs together train about the schedule's steps (the schedule itself
        for one env)."""
        if self.train_envs == 1:
            return self.schedule
        subtasks = tuple(
            replace(sub, steps=env_steps(sub.steps, self.train_envs))
            for sub in self.schedule.subtasks
        )
        return Schedule(self.schedule.name, subtasks)

    def shard_envs(self) -> list[int]:
        """Indices of the training envs this shard serves (``i % sim_processes == shard``)."""
        return [i for i in range(self.train_envs) if i % self.sim_processes == self.shard]


def env_steps(steps: int, envs: int) -> int:
    """Steps of one sub-task in each of ``envs`` training envs: ``steps // envs``."""
    return steps // envs


def resolve(doc: dict[str, Any]) -> SimSettings:
    """Resolve the simulator's settings from an experiment document.

    :raises ConfigError: with the field named.
    """
    exp = section(doc, "experiment")
    seed = seed_of(doc)
    world_name = exp.get("world", "default")
    try:
        named = named_world(world_name)
    except (ValueError, TypeError, KeyError) as exc:
        raise ConfigError(f"[experiment].world: {exc}") from exc
    try:
        world = apply_overrides(named, section(doc, "world"))
    except (ValueError, TypeError, KeyError) as exc:
        raise ConfigError(f"[world]: {exc}") from exc
    schedule = _schedule(doc, exp.get("schedule", "paper"))
    train_steps = exp.get("train_steps")
    if train_steps is not None:
        integer(train_steps, "[experiment].train_steps", 1, MAX_STEPS)
        schedule = schedule.with_steps(train_steps)
    realtime = exp.get("realtime", False)
    if not isinstance(realtime, bool):
        raise ConfigError(f"[experiment].realtime: must be true or false, got {realtime!r}")
    resend = exp.get("resend_after", 0.5)
    if isinstance(resend, bool) or not isinstance(resend, int | float) or not 0 < resend < 60:
        raise ConfigError(f"[experiment].resend_after: seconds in (0, 60), got {resend!r}")
    # Every sub-task's world must build now, not at its onset hours later.
    for i, sub in enumerate(schedule.subtasks):
        try:
            world_for(world, sub)
        except (ValueError, TypeError, KeyError) as exc:
            raise ConfigError(f"schedule sub-task {i} ({sub.track}): {exc}") from exc
    every = checkpoint_every(doc)
    n_envs = train_envs(doc)
    n_procs = sim_processes(doc)
    for i, sub in enumerate(schedule.subtasks):
        if env_steps(sub.steps, n_envs) < 1:
            raise ConfigError(
                f"[experiment].train_envs: {n_envs} envs leave sub-task {i} ({sub.track}) "
                f"less than one step each (its steps {sub.steps}, from [experiment].train_steps "
                "or the schedule, are divided among the envs)"
            )
    return SimSettings(
        seed, str(world_name), world, schedule, realtime, float(resend), every, n_envs, n_procs
    )


def with_shard(settings: SimSettings, shard: int) -> SimSettings:
    """``settings`` for simulator process ``shard``.

    :raises ConfigError: ``shard`` outside 0..sim_processes-1.
    """
    if (
        isinstance(shard, bool)
        or not isinstance(shard, int)
        or not 0 <= shard < settings.sim_processes
    ):
        raise ConfigError(
            f"--shard: {shard!r} is not a shard of this experiment: [experiment].sim_processes "
            f"is {settings.sim_processes}, so shards are 0..{settings.sim_processes - 1}"
        )
    return replace(settings, shard=shard)


def _user_schedules(doc: dict[str, Any]) -> dict[str, Schedule]:
    """Every ``[schedules.NAME]`` of the file, parsed: a broken one is refused even when unused."""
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


def _schedule(doc: dict[str, Any], spec: Any) -> Schedule:
    user = _user_schedules(doc)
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


def world_for(base: WorldConfig, subtask: SubTask) -> WorldConfig:
    """The world of one sub-task: the experiment's world with the sub-task's overrides."""
    return apply_overrides(base, subtask.overrides)


def to_data(settings: SimSettings) -> dict[str, Any]:
    """The resolved settings as plain data, for the run directory's ``config.json``."""
    return {
        "seed": settings.seed,
        "world": settings.world_name,
        "schedule": settings.schedule.to_data(),
        "realtime": settings.realtime,
        "resend_after": settings.resend_after,
        "checkpoint_every": settings.checkpoint_every,
    }
