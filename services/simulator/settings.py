"""The simulator's part of the experiment file: world, schedule, seed, clock mode.

Pure logic: turns the document into the phases the node runs, and refuses a bad schedule, track,
scene or override before any process starts (``trackshift up`` calls :func:`resolve`).
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Any

from services.common.config_file import (
    ConfigError,
    checkpoint_every,
    section,
    seed_of,
    sim_processes,
    train_envs,
)
from services.common.schedule import (
    Schedule,
    env_schedule,
    experiment_schedule,
    user_schedules,
)
from services.simulator.schedule import normalise, validate
from services.simulator.world import WorldConfig, apply_overrides, mix_worlds, named_world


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
        """The schedule each training env runs (``services.common.schedule.env_schedule``)."""
        return env_schedule(self.schedule, self.train_envs)

    def shard_envs(self) -> list[int]:
        """Indices of the training envs this shard serves (``i % sim_processes == shard``)."""
        return [i for i in range(self.train_envs) if i % self.sim_processes == self.shard]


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
    schedule = _schedule(doc)
    realtime = exp.get("realtime", False)
    if not isinstance(realtime, bool):
        raise ConfigError(f"[experiment].realtime: must be true or false, got {realtime!r}")
    resend = exp.get("resend_after", 0.5)
    if isinstance(resend, bool) or not isinstance(resend, int | float) or not 0 < resend < 60:
        raise ConfigError(f"[experiment].resend_after: seconds in (0, 60), got {resend!r}")
    # Every sub-task's world must build now, not at its onset hours later.
    for i, sub in enumerate(schedule.subtasks):
        try:
            mix_worlds(world, sub.overrides)
        except (ValueError, TypeError, KeyError) as exc:
            raise ConfigError(f"schedule sub-task {i} ({sub.track}): {exc}") from exc
    every = checkpoint_every(doc)
    n_envs = train_envs(doc)
    n_procs = sim_processes(doc)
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


def _schedule(doc: dict[str, Any]) -> Schedule:
    """The document's schedule (its structure: ``experiment_schedule``), its tracks and
    overrides checked against the world, every ``[schedules.NAME]`` too, even when unused."""
    schedule = experiment_schedule(doc)
    for name, user in user_schedules(doc).items():
        try:
            validate(user)
        except (ValueError, TypeError, KeyError) as exc:
            raise ConfigError(f"[schedules.{name}]: {exc}") from exc
    try:
        validate(schedule)
        return normalise(schedule)
    except (ValueError, TypeError, KeyError) as exc:
        raise ConfigError(f"[experiment].schedule: {exc}") from exc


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
