"""The simulator's checks of a schedule: its tracks exist and its overrides build a world.

The schedule itself is data, shared by every service (``services.common.schedule``); what a
track name or an override means is the simulator's world, so it is checked here.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from typing import Any

from services.common.schedule import Schedule, plain
from services.simulator.tracks import known_tracks, load_track
from services.simulator.world import MIX_KEYS, apply_overrides, mix_worlds, named_world


def validate(schedule: Schedule) -> None:
    """Check every sub-task: a known track (or a track file that loads), valid overrides (each
    entry of a ``mix`` as a setting of its own, ``mix_period`` with it).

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
            mix_worlds(named_world("default"), task.overrides)
        except (ValueError, TypeError, KeyError) as exc:
            raise ValueError(f"schedule {where}: {exc}") from None


def normalise(schedule: Schedule) -> Schedule:
    """``schedule`` with each override as the world holds it, as plain data (``motor_gains =
    [1, 0.5]`` becomes ``[1.0, 0.5]``), so the resolved document records the values run.

    :raises ValueError: an override the world refuses (:func:`validate` first names the sub-task)
    """
    subtasks = []
    for task in schedule.subtasks:
        subtasks.append(dataclasses.replace(task, overrides=_normalised(task.overrides)))
    return Schedule(schedule.name, tuple(subtasks))


def _normalised(overrides: Mapping[str, Any]) -> dict[str, Any]:
    """``overrides`` with each world field as the world holds it; a ``mix`` keeps its shape
    (each entry its own keys only), so the events carry the mix as it was given."""
    fields = {k: v for k, v in overrides.items() if k not in MIX_KEYS}
    world = apply_overrides(named_world("default"), fields)
    out: dict[str, Any] = {}
    for key, value in overrides.items():
        if key == "mix":
            out[key] = [_normalised(entry) for entry in value]
        elif key == "mix_period":
            out[key] = value
        else:
            out[key] = plain(getattr(world, key))
    return out
