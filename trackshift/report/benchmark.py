"""Continual World's metrics of a schedule against its reference runs (docs/METRICS.md,
"Against references").

Continual World (Wolczyk et al. 2021) judges a method by its average performance at the end,
its forgetting and its forward transfer, the last against a reference that learns each task
alone. Its tasks score a success rate in [0, 1]; here a setting scores reward per step, at most
:data:`TOP`, so the normalisations use TOP where Continual World uses 1.

References come from the same report. A run of one sub-task on a setting of the schedule is that
setting's **single-task** reference; a run whose first sub-task mixes settings (overrides
``mix``) is a **multi-task** reference, read from the policy frozen after that sub-task (matrix
row 1) on the columns that hold the schedule's settings.

- ``auc``: the area under a phase's training curve divided by its length, which is the phase's
  training reward per step (its history);
- ``forward_transfer[j] = (auc_j - auc_ref) / (TOP - auc_ref)`` with ``auc_ref`` the mean over
  the single-task reference runs of sub-task j's setting (Continual World's FT_i; revisits
  included, as its 20-task sequence repeats its 10 tasks);
- ``recovery[j]``, for a sub-task j that revisits a setting: the training steps into phase j
  until a window of its training curve first reaches ``RECOVERY`` of the best window the earlier
  visits of that setting reached; None when it never does, undefined when that best is <= 0.
- ``loss_before_revisit``: for each sub-task j whose setting a later sub-task k revisits (the
  first such k), ``R[j+1][j] - R[k][j]``: what the sub-tasks between the visits took from j,
  measured on the policy that starts the revisit, before the revisit retrains it; the run's
  score is the mean over those j (None without a revisit).

Pure logic over :class:`~trackshift.report.runs.Run` objects.
"""

from __future__ import annotations

import json
import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from trackshift.report.runs import Run

TOP = 0.5
"""The highest reward per step (docs/WORLD.md, "Deviation and reward")."""
RECOVERY = 0.9
"""The fraction of the earlier best a revisit must reach to count as recovered."""

Setting = tuple[str, str]
"""(track, overrides as sorted JSON): a schedule column's identity."""


def settings_of(run: Run) -> list[Setting]:
    """Each sub-task's setting, as the report's schedule signature spells it."""
    return [
        (str(s["track"]), json.dumps(s.get("overrides") or {}, sort_keys=True))
        for s in run.subtasks
    ]


def is_multitask(run: Run) -> bool:
    """The run's first sub-task interleaves settings (its overrides hold ``mix``)."""
    subs = run.subtasks
    return bool(subs) and "mix" in (subs[0].get("overrides") or {})


def phase_auc(run: Run, index: int) -> float:
    """Sub-task ``index``'s training reward per step: its training curve's area over its
    length."""
    return float(run.subtasks[index]["history"]["reward_per_step"])


def forward_transfer(auc: float, auc_ref: float, top: float = TOP) -> float:
    """Continual World's forward transfer of one phase against its single-task reference.

    :param auc: the phase's normalised area under the training curve.
    :param auc_ref: the reference's, on the same setting and for the same steps.
    :param top: the highest score (the area of a curve that is at the top throughout).
    :raises ValueError: a reference already at the top (the ratio is undefined).
    """
    if not auc_ref < top:
        raise ValueError(f"forward transfer: the reference's area {auc_ref} is not below {top}")
    return (auc - auc_ref) / (top - auc_ref)


def train_curve(run: Run, index: int) -> list[tuple[int, float]] | None:
    """Sub-task ``index``'s training curve: (steps into the phase at the window's end, reward
    per step of the window), or None when the run has none (results before schema 3)."""
    curves = run.results.get("train_curve")
    if not isinstance(curves, list) or index >= len(curves):
        return None
    return [(int(point[0]), float(point[1])) for point in curves[index]]


def recovery_steps(
    earlier: Sequence[Sequence[tuple[int, float]]],
    revisit: Sequence[tuple[int, float]],
    fraction: float = RECOVERY,
) -> int | None:
    """Steps into a revisit until its curve first reaches ``fraction`` of the earlier best.

    :param earlier: the training curves of the earlier visits of the setting.
    :param revisit: the revisit's curve, (steps at the window's end, reward per step).
    :param fraction: of the earlier best window.
    :returns: the steps at the end of the first window that reaches it, or None if none does.
    :raises ValueError: no earlier window, or an earlier best <= 0 (a fraction of it is not a
        lower bar).
    """
    windows = [v for curve in earlier for _, v in curve]
    if not windows:
        raise ValueError("recovery: no earlier window")
    best = max(windows)
    if best <= 0:
        raise ValueError(f"recovery: the earlier best {best} is not positive")
    for end, value in revisit:
        if value >= fraction * best:
            return end
    return None


@dataclass(frozen=True)
class References:
    """The reference levels of a schedule's settings (None where the report has no run)."""

    single_auc: dict[Setting, float]
    """setting -> mean area under the single-task reference's training curve."""
    single_final: dict[Setting, float]
    """setting -> mean reward per step of the single-task reference's final policy."""
    single_runs: dict[Setting, int]
    multitask_final: dict[Setting, float]
    """setting -> mean reward per step of the multi-task policy on it."""
    multitask_runs: int


def references(runs: Sequence[Run], schedule: Sequence[Setting]) -> References:
    """The single-task and multi-task references among ``runs`` for ``schedule``'s settings.

    :param runs: every run of the report.
    :param schedule: the settings of the schedule's sub-tasks.
    """
    wanted = set(schedule)
    auc: dict[Setting, list[float]] = {}
    final: dict[Setting, list[float]] = {}
    multi: dict[Setting, list[float]] = {}
    n_multi = 0
    for run in runs:
        own = settings_of(run)
        m = run.matrix
        grid = None if m is None else m.get("reward_per_step")
        if len(own) == 1 and own[0] in wanted:
            auc.setdefault(own[0], []).append(phase_auc(run, 0))
            if grid is not None and grid[1][0] is not None:
                final.setdefault(own[0], []).append(float(grid[1][0]))
        elif is_multitask(run) and grid is not None:
            cells = {s: grid[1][c] for c, s in enumerate(own) if c > 0 and s in wanted}
            if cells and all(v is not None for v in cells.values()):
                n_multi += 1
                for s, v in cells.items():
                    multi.setdefault(s, []).append(float(v))

    def mean(d: dict[Setting, list[float]]) -> dict[Setting, float]:
        return {k: float(np.mean(v)) for k, v in d.items()}

    return References(
        mean(auc), mean(final), {k: len(v) for k, v in auc.items()}, mean(multi), n_multi
    )


def run_scores(run: Run, refs: References) -> dict[str, Any]:
    """One run's Continual World scores against ``refs``.

    :returns: ``forward_transfer`` (per sub-task, None without a reference), its mean over the
        sub-tasks that have one (None if none), ``recovery`` (per sub-task: None for a first
        visit or one that never recovers; see ``recovered``), ``recovered`` (per revisit:
        True/False, None where undefined) and ``mean_recovery`` (the mean over revisits that
        recovered, None if none did).
    """
    settings = settings_of(run)
    ft: list[float | None] = []
    for j, s in enumerate(settings):
        ref = refs.single_auc.get(s)
        undefined = ref is None or ref >= TOP  # no reference, or one the ratio cannot use
        ft.append(None if ref is None or undefined else forward_transfer(phase_auc(run, j), ref))
    recovery: list[int | None] = [None] * len(settings)
    recovered: list[bool | None] = [None] * len(settings)
    for j, s in enumerate(settings):
        earlier_idx = [i for i in range(j) if settings[i] == s]
        if not earlier_idx:
            continue
        curve = train_curve(run, j)
        earlier = [train_curve(run, i) for i in earlier_idx]
        if curve is None or any(c is None for c in earlier):
            continue
        try:
            steps = recovery_steps([c for c in earlier if c is not None], curve)
        except ValueError:
            continue
        recovery[j] = steps
        recovered[j] = steps is not None
    defined_ft = [f for f in ft if f is not None]
    done = [r for r in recovery if r is not None]
    return {
        "forward_transfer": ft,
        "mean_forward_transfer": float(np.mean(defined_ft)) if defined_ft else None,
        "recovery": recovery,
        "recovered": recovered,
        "mean_recovery": float(np.mean(done)) if done else None,
    }


def loss_before_revisit(
    grid: Sequence[Sequence[float]], settings: Sequence[Setting]
) -> float | None:
    """The mean loss of a setting between its first visit and its revisit (module docstring).

    :param grid: the task x policy matrix (``n + 1`` rows, row 0 the untrained policy, row
        ``k + 1`` frozen after sub-task ``k``; ``n`` columns), complete.
    :param settings: each sub-task's setting (:func:`settings_of`).
    :returns: the mean of ``R[j+1][j] - R[k][j]`` over the sub-tasks j that a later sub-task k
        revisits, or None when no sub-task is revisited.
    :raises ValueError: a matrix whose shape does not fit ``settings``.
    """
    n = len(settings)
    if len(grid) != n + 1 or any(len(row) != n for row in grid):
        raise ValueError(f"loss before revisit: a matrix of {n + 1} rows of {n} expected")
    losses = []
    for j in range(n):
        k = next((k for k in range(j + 1, n) if settings[k] == settings[j]), None)
        if k is not None:
            losses.append(float(grid[j + 1][j]) - float(grid[k][j]))
    return float(np.mean(losses)) if losses else None


def finite(values: Sequence[float | None]) -> list[float]:
    """The defined, finite values."""
    return [v for v in values if v is not None and math.isfinite(v)]
