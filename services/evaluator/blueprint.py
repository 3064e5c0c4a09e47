"""Entity paths, evaluation names and the default Rerun layout of a run's recording.

The paths live here, next to the layout that refers to them, so the logger (`recording.py`) and
the blueprint cannot drift apart. What a run logs is under four roots:

- ``train/...``: the training stream (reward, episodes, learner statistics, camera, sub-tasks);
- ``eval/<policy>/<setting>/...``: one frozen policy on one setting (a cell of the task x
  policy matrix), e.g. ``eval/after_s2/s3_slalom``;
- ``curve/...``: the learning curve (the learner's periodic snapshots, each evaluated briefly);
- ``legend/actions``: the action table (index 1-9 and wheel speeds), static.

Timelines: ``step`` (the training env's step) and ``sim_time`` (its simulated seconds) for
training, ``episode`` for the episode entities, ``eval_step`` (the evaluation's own step, its
blocks one after the other) for evaluations. The layout is built once, before any data, from the
schedule: a tab for training, one for the learning curve, then one per frozen policy in schedule
order holding one sub-tab per setting it is evaluated on.
"""

from __future__ import annotations

import re
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import rerun.blueprint as rrb

from protocol.actions import ACTION_GROUPS, ACTIONS
from services.evaluator.plan import EvalPlan

STEP_TIMELINE = "step"
SIM_TIME_TIMELINE = "sim_time"
EPISODE_TIMELINE = "episode"
EVAL_STEP_TIMELINE = "eval_step"

TRAIN_REWARD = "train/reward"
TRAIN_EPISODE_RETURN = "train/episode_return"
TRAIN_EPISODE_LENGTH = "train/episode_length"
TRAIN_EPSILON = "train/epsilon"
TRAIN_LOSS = "train/loss"
TRAIN_CAMERA = "train/camera"
TRAIN_SUBTASK = "train/subtask"
TRAIN_SUBTASK_INDEX = "train/subtask_index"
CURVE_REWARD_PER_STEP = "curve/reward_per_step"
CURVE_DEVIATION = "curve/deviation"
CURVE_REWARD = "curve/reward"
ACTIONS_LEGEND = "legend/actions"

DEVIATION_LABEL = "deviation (d - W/2)/(W/2)"
"""The unit of every deviation series: the report's normalised deviation, 0 on the line."""


def eval_root(name: str) -> str:
    """The root of one evaluation's entities.

    :param name: the evaluation's name, e.g. ``"after_s2/s3_slalom"`` (`matrix_eval_name`).
    """
    return f"eval/{name}"


def eval_path(name: str, leaf: str) -> str:
    """One entity of an evaluation.

    :param name: the evaluation's name.
    :param leaf: ``camera``, ``topdown/track``, ``topdown/robot``, ``topdown/trajectory``,
        ``deviation``, ``reward``, ``action`` or ``action_histogram``.
    """
    return f"{eval_root(name)}/{leaf}"


def curve_path(root: str, version: int) -> str:
    """One snapshot's series under a learning-curve root (`CURVE_DEVIATION`, `CURVE_REWARD`)."""
    return f"{root}/v{version}"


def _safe(text: str) -> str:
    """A track name as one entity path part (a track may be named by a file path)."""
    return re.sub(r"[^A-Za-z0-9_-]+", "_", text).strip("_") or "track"


def policy_key(row: int) -> str:
    """A matrix row's entity part: ``untrained`` (row 0) or ``after_s<row>`` (1-based)."""
    return "untrained" if row == 0 else f"after_s{row}"


def matrix_eval_name(row: int, column: int, track: str) -> str:
    """The evaluation name of the policy of matrix row ``row`` on column ``column``'s setting
    (every block of the cell: they follow one another on ``eval_step``).

    :param row: 0 for the untrained policy, i for the policy frozen after sub-task i (1-based).
    :param column: the setting's index (0-based; shown 1-based as ``s<column + 1>``).
    :param track: the setting's track.
    """
    return f"{policy_key(row)}/s{column + 1}_{_safe(track)}"


def _overrides_label(overrides: Mapping[str, Any]) -> str:
    if not overrides:
        return ""
    text = ", ".join(f"{k}={v}" for k, v in sorted(overrides.items()))
    return f" ({text[:40]}{'...' if len(text) > 40 else ''})"


@dataclass(frozen=True)
class EvalView:
    """One evaluation the layout shows: a frozen policy on a setting."""

    name: str
    """Its entity name under ``eval/`` (`matrix_eval_name`)."""
    label: str
    """What it shows, e.g. ``"on S3 slalom"``."""
    track: str
    """The setting's track, drawn in its top-down view."""


@dataclass(frozen=True)
class PolicyTab:
    """One frozen policy's tab: its evaluations on the settings, in column order."""

    label: str
    """The policy, e.g. ``"after S2 zero"`` or ``"untrained (v0)"``."""
    views: tuple[EvalView, ...]
    """Its evaluations."""


def schedule_tabs(plan: EvalPlan, count: int) -> list[PolicyTab]:
    """The evaluation tabs of a run whose schedule (``plan.settings``) is known: one per matrix
    row (untrained, then after each sub-task, in schedule order), each with the settings it is
    evaluated on (a revisited setting once, at its first column).

    :param plan: an evaluation plan with every setting of the schedule added.
    :param count: the schedule's number of sub-tasks.
    """
    settings = plan.settings
    columns = [c for c in range(count) if c in settings and plan.first_of(c) == c]
    tabs = []
    for row in range(count + 1):
        label = "untrained (v0)" if row == 0 else f"after S{row} {settings[row - 1]['track']}"
        views = tuple(
            EvalView(
                matrix_eval_name(row, c, settings[c]["track"]),
                f"on S{c + 1} {settings[c]['track']}{_overrides_label(settings[c]['overrides'])}",
                settings[c]["track"],
            )
            for c in columns
            if plan.wanted(row, c)
        )
        if views:
            tabs.append(PolicyTab(label, views))
    return tabs


def actions_legend() -> str:
    """The action table as Markdown: the paper's index 1-9, wheel speeds, direction."""
    lines = ["| action | left m/s | right m/s | |", "| --- | --- | --- | --- |"]
    for i, ((left, right), group) in enumerate(zip(ACTIONS, ACTION_GROUPS, strict=True)):
        what = "no movement" if left == right == 0 else group
        lines.append(f"| {i + 1} | {left:g} | {right:g} | {what} |")
    return "\n".join(lines)


def _whole(*timelines: str) -> list[rrb.VisibleTimeRange]:
    """The whole of each timeline, whatever the time cursor: a view opens on the full run."""
    return [
        rrb.VisibleTimeRange(
            t, start=rrb.TimeRangeBoundary.infinite(), end=rrb.TimeRangeBoundary.infinite()
        )
        for t in timelines
    ]


def _series(origin: str, name: str, *timelines: str) -> rrb.TimeSeriesView:
    return rrb.TimeSeriesView(origin=origin, name=name, time_ranges=_whole(*timelines))


def _training_tab() -> rrb.Container:
    train = (STEP_TIMELINE, SIM_TIME_TIMELINE)
    return rrb.Vertical(
        rrb.Horizontal(
            _series(TRAIN_REWARD, "reward per step", *train),
            _series(TRAIN_EPISODE_RETURN, "episode return", STEP_TIMELINE, EPISODE_TIMELINE),
        ),
        rrb.Horizontal(
            _series(TRAIN_EPSILON, "epsilon", STEP_TIMELINE),
            _series(TRAIN_LOSS, "loss", STEP_TIMELINE),
            _series(TRAIN_SUBTASK_INDEX, "sub-task", STEP_TIMELINE),
        ),
        rrb.Horizontal(
            rrb.Spatial2DView(origin=TRAIN_CAMERA, name="training camera"),
            rrb.TextLogView(origin=TRAIN_SUBTASK, name="sub-task boundaries"),
            column_shares=[3, 1],
        ),
        row_shares=[2, 2, 1],
        name="training",
    )


def _curve_tab() -> rrb.Container:
    return rrb.Vertical(
        _series(
            CURVE_REWARD_PER_STEP, "reward per step of each snapshot (training step)", STEP_TIMELINE
        ),
        rrb.Horizontal(
            _series(CURVE_DEVIATION, f"{DEVIATION_LABEL} per snapshot", EVAL_STEP_TIMELINE),
            _series(CURVE_REWARD, "reward per snapshot", EVAL_STEP_TIMELINE),
        ),
        name="learning curve",
    )


def _eval_container(name: str, label: str) -> rrb.Container:
    root = eval_root(name)
    return rrb.Vertical(
        rrb.Horizontal(
            rrb.Spatial2DView(
                origin=eval_path(name, "topdown"),
                name="top-down (x, -y) m",
                # The trajectory is logged as one segment per step; showing its history makes
                # the whole path so far visible while the robot point stays the latest one.
                overrides={
                    f"/{eval_path(name, 'topdown/trajectory')}": rrb.VisibleTimeRanges(
                        rrb.VisibleTimeRange(
                            EVAL_STEP_TIMELINE,
                            start=rrb.TimeRangeBoundary.infinite(),
                            end=rrb.TimeRangeBoundary.cursor_relative(),
                        )
                    )
                },
            ),
            rrb.Vertical(
                rrb.Spatial2DView(origin=f"{root}/camera", name="camera"),
                rrb.BarChartView(origin=f"{root}/action_histogram", name="actions 1-9 (count)"),
                rrb.TextDocumentView(origin=ACTIONS_LEGEND, name="actions: wheel speeds"),
                row_shares=[1, 2, 3],
            ),
            column_shares=[3, 2],
        ),
        rrb.Horizontal(
            _series(f"{root}/deviation", DEVIATION_LABEL, EVAL_STEP_TIMELINE),
            _series(f"{root}/action", "action 1-9", EVAL_STEP_TIMELINE),
            _series(f"{root}/reward", "reward", EVAL_STEP_TIMELINE),
        ),
        row_shares=[3, 2],
        name=label,
    )


def _policy_tab(tab: PolicyTab, active: int = 0) -> rrb.Container:
    if len(tab.views) == 1:
        view = tab.views[0]
        return _eval_container(view.name, f"{tab.label}, {view.label}")
    views = (_eval_container(v.name, v.label) for v in tab.views)
    return rrb.Tabs(*views, name=tab.label, active_tab=active)


def default_blueprint(
    tabs: Sequence[PolicyTab],
    *,
    curve: bool = True,
    open_on: tuple[int, int] | None = None,
) -> rrb.Blueprint:
    """The layout the viewer opens on: training, the learning curve, one tab per frozen policy.
    The time cursor follows the latest data: a finished run's file opens at its end, with
    every trajectory whole.

    :param tabs: the evaluation tabs in schedule order (`schedule_tabs`); none: one tab showing
        every evaluation at once (a run whose schedule is not known in advance).
    :param curve: include the learning-curve tab.
    :param open_on: open on this (policy tab, setting) of ``tabs`` and the ``eval_step``
        timeline instead of the training tab and ``step``.
    """
    parts: list[rrb.Container] = [_training_tab()]
    if curve:
        parts.append(_curve_tab())
    first_eval = len(parts)
    if tabs:
        parts += [
            _policy_tab(t, open_on[1] if open_on and open_on[0] == i else 0)
            for i, t in enumerate(tabs)
        ]
    else:
        parts.append(
            rrb.Vertical(
                rrb.Spatial2DView(origin="eval", name="top-down (x, -y) m"),
                _series("eval", "every evaluation's series", EVAL_STEP_TIMELINE),
                name="evaluations",
            )
        )
    active = 0 if open_on is None else first_eval + open_on[0]
    timeline = STEP_TIMELINE if open_on is None else EVAL_STEP_TIMELINE
    return rrb.Blueprint(
        rrb.Tabs(*parts, active_tab=active),
        rrb.TimePanel(timeline=timeline, play_state="following"),
        collapse_panels=False,
    )
