"""``results.json``: the run's figures in the paper's shape (schema ``trackshift.results/3``).

Version 2 kept every field of version 1 and added the task x policy matrix (``settings``,
``matrix``), the forgetting and transfer derived from it (``transfer``, docs/METRICS.md) and the
learning curve of periodic evaluations (``learning_curve``). Version 3 keeps every field of
version 2 and adds each cell's blocks and standard error (``matrix_blocks``, ``matrix_se``),
which column's evaluation each column is (``setting_of_column``) and the training curve
(``train_curve``).

``overall`` sums the sub-tasks' ``sum_reward`` as the paper's tables do, and also gives the mean
episode return and reward per step over all phases, so phases of different length compare.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

from services.common.statefile import expect, expect_dict
from services.evaluator.metrics import PhaseStats, TrainCurve
from services.evaluator.plan import Cell, EvalPlan
from services.evaluator.transfer import transfer_metrics

SCHEMA = "trackshift.results/3"


@dataclass
class SubtaskResult:
    """History and last-policy figures of one sub-task."""

    index: int
    track: str
    train_steps: int
    overrides: dict[str, Any] = field(default_factory=dict)
    history: PhaseStats = field(default_factory=PhaseStats)
    last_policy: PhaseStats | None = None
    eval_steps: int = 0
    policy_version: int | None = None
    action_counts: list[int] | None = None
    curve: TrainCurve = field(default_factory=TrainCurve)
    """The training curve (``train_curve`` in results.json)."""

    def to_data(self) -> dict[str, Any]:
        """As plain data (the overrides are already: they come from sub-task events)."""
        return {
            "index": self.index,
            "track": self.track,
            "train_steps": self.train_steps,
            "overrides": self.overrides,
            "history": self.history.to_data(),
            "last_policy": None if self.last_policy is None else self.last_policy.to_data(),
            "eval_steps": self.eval_steps,
            "policy_version": self.policy_version,
            "action_counts": self.action_counts,
            "train_curve": self.curve.to_data(),
        }

    @classmethod
    def from_data(cls, data: Any) -> SubtaskResult:
        """Inverse of :meth:`to_data`.

        :raises ValueError: malformed data.
        """
        names = ("index", "track", "train_steps", "overrides", "history", "last_policy",
                 "eval_steps", "policy_version", "action_counts", "train_curve")  # fmt: skip
        d = expect_dict(data, names, "subtask")
        counts = expect(d["action_counts"], (list, type(None)), "subtask.action_counts")
        for c in counts or []:
            expect(c, int, "subtask.action_counts[]")
        last = d["last_policy"]
        return cls(
            index=expect(d["index"], int, "subtask.index"),
            track=expect(d["track"], str, "subtask.track"),
            train_steps=expect(d["train_steps"], int, "subtask.train_steps"),
            overrides=expect(d["overrides"], dict, "subtask.overrides"),
            history=PhaseStats.from_data(d["history"]),
            last_policy=None if last is None else PhaseStats.from_data(last),
            eval_steps=expect(d["eval_steps"], int, "subtask.eval_steps"),
            policy_version=expect(d["policy_version"], (int, type(None)), "subtask.policy_version"),
            action_counts=counts,
            curve=TrainCurve.from_data(d["train_curve"]),
        )


def _overall(parts: list[PhaseStats]) -> dict[str, float | int]:
    total = PhaseStats()
    for p in parts:
        total.sum_reward += p.sum_reward
        total.steps += p.steps
        total.episodes += p.episodes
        total.terminations += p.terminations
    return total.as_dict()


def build_results(
    run_id: str, preset: str, seed: int, subtasks: list[SubtaskResult], **extra: Any
) -> dict[str, Any]:
    """The results document.

    :param run_id: the run's id.
    :param preset: the learner preset.
    :param seed: the experiment seed.
    :param subtasks: every sub-task, in schedule order, each with its last-policy evaluation.
    :param extra: further top-level fields (rejection counts, timings).
    """
    out_subtasks = []
    for s in subtasks:
        if s.last_policy is None:
            raise ValueError(f"sub-task {s.index} has no last-policy evaluation")
        out_subtasks.append(
            {
                "index": s.index,
                "track": s.track,
                "overrides": s.overrides,
                "train_steps": s.train_steps,
                "history": s.history.as_dict(),
                "last_policy": {
                    **s.last_policy.as_dict(),
                    "eval_steps": s.eval_steps,
                    "policy_version": s.policy_version,
                    "action_counts": s.action_counts,
                },
            }
        )
    return {
        "schema": SCHEMA,
        "run_id": run_id,
        "preset": preset,
        "seed": seed,
        "subtasks": out_subtasks,
        "overall": {
            "history": _overall([s.history for s in subtasks]),
            "last_policy": _overall([s.last_policy for s in subtasks if s.last_policy]),
        },
        **extra,
    }


def results_table(results: dict[str, Any]) -> str:
    """The paper-style table (Sigma per sub-task and overall, history and last policy) as text."""
    subs = results["subtasks"]
    head = ["", *[f"S{s['index'] + 1} {s['track']}" for s in subs], "overall"]
    rows = []
    for part in ("history", "last_policy"):
        for metric in ("sum_reward", "reward_per_step", "episodes"):
            cells = [
                f"{s[part][metric]:.3f}"
                if isinstance(s[part][metric], float)
                else str(s[part][metric])
                for s in subs
            ]
            total = results["overall"][part][metric]
            cells.append(f"{total:.3f}" if isinstance(total, float) else str(total))
            rows.append([f"{part.replace('_', ' ')} {metric}", *cells])
    widths = [max(len(r[i]) for r in [head, *rows]) for i in range(len(head))]
    lines = [
        "  ".join(
            c.rjust(w) if j else c.ljust(w) for j, (c, w) in enumerate(zip(r, widths, strict=True))
        )
        for r in [head, *rows]
    ]
    return "\n".join(lines)


def matrix_fields(plan: EvalPlan, n: int) -> dict[str, Any]:
    """The matrix fields from a finished :class:`~services.evaluator.plan.EvalPlan`.

    Every column has its cells, a revisited setting's read from its first column. Cells the
    plan did not want (``matrix = false``) are None; ``transfer`` needs the full matrix.
    """
    rows = range(n + 1)
    cols = range(n)
    cells = [[plan.result(r, c) for c in cols] for r in rows]

    def grid(metric: str) -> list[list[float | None]]:
        return [[None if cell is None else cell.stats.as_dict()[metric] for cell in row]
                for row in cells]  # fmt: skip

    rps = grid("reward_per_step")
    known = [[v for v in row if v is not None] for row in rps]
    full = all(len(row) == n for row in known)
    transfer = transfer_metrics(known) if full else None
    return {
        "settings": [{"index": c, **plan.settings[c]} for c in cols],
        "setting_of_column": [plan.first_of(c) for c in cols],
        "matrix": {
            "rows": [{"policy_version": plan.rows.get(r), "after_subtask": r - 1} for r in rows],
            "reward_per_step": rps,
            "sum_reward": grid("sum_reward"),
            "line_losses": grid("line_losses"),
            "eval_steps": plan.eval_steps,
            "eval_blocks": plan.eval_blocks,
            "block_steps": plan.block_steps,
            "eval_overrides": dict(plan.eval_overrides),
        },
        "matrix_se": [[None if c is None else c.standard_error() for c in row] for row in cells],
        "matrix_blocks": [[None if c is None else c.block_values() for c in row] for row in cells],
        "transfer": transfer,
    }


def assemble_results(
    run_id: str,
    preset: str,
    seed: int,
    subtasks: Mapping[int, SubtaskResult],
    plan: EvalPlan,
    n: int,
    **extra: Any,
) -> dict[str, Any]:
    """The results document of a finished run: each sub-task with its own policy's evaluation
    (matrix cell (i + 1, i), a revisited setting's from its first column), the matrix fields,
    the training curves and ``extra``.

    :param run_id: the run's id.
    :param preset: the learner preset.
    :param seed: the experiment seed.
    :param subtasks: the sub-tasks' history, by index (``subtasks`` is not changed).
    :param plan: the finished plan (:meth:`EvalPlan.complete` for ``n``).
    :param n: the number of sub-tasks.
    :param extra: further top-level fields (learning curve, timing, rejection counts).
    :raises KeyError: a sub-task or its own cell is missing.
    """
    subs = []
    for i in range(n):
        cell = plan.result(i + 1, i)
        if cell is None:
            raise KeyError(f"sub-task {i}: its own policy's evaluation is not done")
        subs.append(
            dataclasses.replace(
                subtasks[i],
                last_policy=cell.stats,
                eval_steps=cell.steps,
                policy_version=cell.version,
                action_counts=list(cell.action_counts),
            )
        )
    curves = {"train_curve": [subtasks[i].curve.as_list() for i in range(n)],
              "train_curve_window": subtasks[0].curve.window if n else None}  # fmt: skip
    return build_results(run_id, preset, seed, subs, **matrix_fields(plan, n), **curves,
                         **extra)  # fmt: skip


def curve_point(cell: Cell, stats: PhaseStats) -> dict[str, Any]:
    """One row of ``learning_curve``: a periodic snapshot's evaluation.

    :param cell: the curve point evaluated (row -1).
    :param stats: what its evaluation summed.
    """
    s = stats.as_dict()
    return {
        "step": cell.at_step,
        "subtask": cell.column,
        "policy_version": cell.version,
        "reward_per_step": s["reward_per_step"],
        "sum_reward": s["sum_reward"],
        "steps": s["steps"],
    }


def trace_document(
    cell: Cell, setting: dict[str, Any], deviation: list[float | None], actions: list[int]
) -> dict[str, Any]:
    """``traces/r{row}-s{column}.json``: the first deviations and actions of a matrix cell.

    :param cell: the matrix cell evaluated.
    :param setting: its setting (``{"track", "overrides"}``).
    :param deviation: the deviation of each frame taken (None: line not seen).
    :param actions: the actions chosen.
    """
    return {
        "policy_version": cell.version,
        "after_subtask": cell.row - 1,
        "setting": setting,
        "setting_index": cell.column,
        "deviation": deviation,
        "actions": actions,
    }
