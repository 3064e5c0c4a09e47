"""``results.json``'s ``boundaries``: how the learner's detected sub-task shifts compare with the
schedule's true ones (``[learner] boundaries = "detected"`` or ``"none"``; docs/METRICS.md).

A true shift is the first step of a sub-task after the first: the learner's step count once it
has learned from the previous sub-task's last frame, plus one. A shift is found by the first
detection at or after it and before the next shift (or the schedule's end); its delay is that
detection's step minus the shift's. Every other detection, before the first shift included, is
a false alarm, counted per 100,000 steps of the schedule.
"""

from __future__ import annotations

import itertools
from collections.abc import Sequence
from typing import Any


def boundary_scores(
    mode: str,
    detector: str | None,
    true_steps: Sequence[int],
    detected_steps: Sequence[int],
    total_steps: int,
    revisits: Sequence[Sequence[int]] | None = None,
) -> dict[str, Any]:
    """The ``boundaries`` object of ``results.json``.

    :param mode: the learner's ``boundaries`` ("detected", "none").
    :param detector: the detector's name (None when nothing detects).
    :param true_steps: the true shifts' steps, increasing.
    :param detected_steps: the learner's detections' steps, increasing.
    :param total_steps: the schedule's steps (the learner's count at its end), > 0.
    :param revisits: with ``recognise``, the learner's recognised returns as [step, task,
        earlier task] (kept as ``revisits``); None for a learner that does not recognise.
    :raises ValueError: steps not increasing, or a non-positive total.
    """
    if total_steps <= 0:
        raise ValueError(f"total_steps: must be > 0, got {total_steps}")
    for name, steps in (("true_steps", true_steps), ("detected_steps", detected_steps)):
        if any(b <= a for a, b in itertools.pairwise(steps)):
            raise ValueError(f"{name}: steps must increase, got {list(steps)}")
    shifts: list[dict[str, Any]] = []
    used: set[int] = set()
    for i, start in enumerate(true_steps):
        end = true_steps[i + 1] if i + 1 < len(true_steps) else total_steps + 1
        hit = next((d for d in detected_steps if start <= d < end), None)
        if hit is not None:
            used.add(hit)
        shifts.append(
            {"step": start, "delay": None if hit is None else hit - start, "missed": hit is None}
        )
    false_alarms = sum(1 for d in detected_steps if d not in used)
    scores: dict[str, Any] = {
        "mode": mode,
        "detector": detector,
        "true_steps": list(true_steps),
        "detected_steps": list(detected_steps),
        "shifts": shifts,
        "found": len(used),
        "false_alarms": false_alarms,
        "false_alarms_per_100k": false_alarms * 100_000 / total_steps,
    }
    if revisits is not None:
        scores["revisits"] = [list(r) for r in revisits]
    return scores
