"""The simulator's checks of a schedule: its tracks exist and its overrides build a world.

The schedule itself is data, shared by every service (``services.common.schedule``); what a
track name or an override means is the simulator's world, so it is checked here.
"""

from __future__ import annotations

import dataclasses

from services.common.schedule import Schedule, plain
from services.simulator.tracks import known_tracks, load_track
from services.simulator.world import apply_overrides, named_world


def validate(schedule: Schedule) -> None:
    """Check every sub-task: a known track (or a track file that loads), valid overrides.

    :raises ValueError: naming the sub-task and the field, listing known names
    """
    names = known_tracks()
    for i, task in enumerate(schedule.subtasks):
        where = f"{schedule.name!r} sub-task {i}"
        is_path = task.track.endswith(".json") or "/" in task.track
        if not is_path and task.track not in names:
            raise ValueError(
                f"schedule {where}: unknown track {task.track!r}; known tracks: {', '.join(names)}"
            )
        try:
            load_track(task.track)  # a track file, or a named one, must exist and parse
            apply_overrides(named_world("default"), task.overrides)
        except (ValueError, TypeError, KeyError) as exc:
            raise ValueError(f"schedule {where}: {exc}") from None


def normalise(schedule: Schedule) -> Schedule:
    """``schedule`` with each override as the world holds it, as plain data (``motor_gains =
    [1, 0.5]`` becomes ``[1.0, 0.5]``), so the resolved document records the values run.

    :raises ValueError: an override the world refuses (:func:`validate` first names the sub-task)
    """
    subtasks = []
    for task in schedule.subtasks:
        world = apply_overrides(named_world("default"), task.overrides)
        overrides = {k: plain(getattr(world, k)) for k in task.overrides}
        subtasks.append(dataclasses.replace(task, overrides=overrides))
    return Schedule(schedule.name, tuple(subtasks))
