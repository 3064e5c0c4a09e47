"""Which evaluations a run needs, in which order: the task x policy matrix and learning curves.

Rows of the matrix are policies: row 0 the untrained policy (version 0), row i + 1 the policy
frozen after sub-task i. Columns are sub-task settings (track + world overrides). A cell is known
once its policy and its setting are: settings arrive with sub-task start events, policies with
announcements, so the plan fills in as the run goes. Pure logic.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

from services.common.statefile import expect, expect_dict, expect_record
from services.evaluator.metrics import PhaseStats


@dataclass(frozen=True)
class Cell:
    """One evaluation: a policy (row, version) on a setting (column), or a learning-curve point."""

    row: int
    """Matrix row (0 = untrained); -1 for a learning-curve point."""
    version: int
    """Policy version evaluated."""
    column: int
    """Setting index (the sub-task whose setting is used)."""
    steps: int
    """Evaluation steps."""
    at_step: int = 0
    """Training step of the snapshot (learning curves)."""

    def to_data(self) -> list[int]:
        return [self.row, self.version, self.column, self.steps, self.at_step]

    @classmethod
    def from_data(cls, data: Any) -> Cell:
        """Inverse of :meth:`to_data`.

        :raises ValueError: malformed data.
        """
        return cls(*expect_record(data, (int,) * 5, "cell"))


@dataclass
class CellResult:
    """What a finished evaluation leaves: its sums and its action counts."""

    version: int
    steps: int
    stats: PhaseStats
    action_counts: list[int]

    def to_data(self) -> dict[str, Any]:
        return {"version": self.version, "steps": self.steps, "stats": self.stats.to_data(),
                "action_counts": self.action_counts}  # fmt: skip

    @classmethod
    def from_data(cls, data: Any) -> CellResult:
        """Inverse of :meth:`to_data`.

        :raises ValueError: malformed data.
        """
        d = expect_dict(data, ("version", "steps", "stats", "action_counts"), "result")
        counts = expect(d["action_counts"], list, "result.action_counts")
        for c in counts:
            expect(c, int, "result.action_counts[]")
        return cls(
            expect(d["version"], int, "result.version"),
            expect(d["steps"], int, "result.steps"),
            PhaseStats.from_data(d["stats"]),
            counts,
        )


@dataclass
class EvalPlan:
    """The evaluations of a run.

    :param eval_steps: steps of a matrix cell (the paper's last-policy evaluation: 5,000).
    :param matrix: evaluate every policy on every setting; False: only each sub-task's own.
    :param curve_steps: steps of a learning-curve evaluation (periodic snapshots).
    """

    eval_steps: int
    matrix: bool = True
    curve_steps: int = 1000
    rows: dict[int, int] = field(default_factory=dict)
    """row -> policy version."""
    settings: dict[int, dict[str, Any]] = field(default_factory=dict)
    """column -> {"track", "overrides"}."""
    started: set[tuple[int, int]] = field(default_factory=set)
    done: dict[tuple[int, int], CellResult] = field(default_factory=dict)
    curve: list[Cell] = field(default_factory=list)

    def to_data(self) -> dict[str, Any]:
        """The plan as plain data (int-keyed dicts and (row, column) pairs kept as such)."""
        return {
            "eval_steps": self.eval_steps,
            "matrix": self.matrix,
            "curve_steps": self.curve_steps,
            "rows": dict(self.rows),
            "settings": dict(self.settings),
            "started": sorted(self.started),
            "done": [[key, result.to_data()] for key, result in self.done.items()],
            "curve": [cell.to_data() for cell in self.curve],
        }

    @classmethod
    def from_data(cls, data: Any) -> EvalPlan:
        """Inverse of :meth:`to_data`.

        :raises ValueError: malformed data.
        """
        names = ("eval_steps", "matrix", "curve_steps", "rows", "settings", "started", "done",
                 "curve")  # fmt: skip
        d = expect_dict(data, names, "plan")
        rows = expect(d["rows"], dict, "plan.rows")
        for r, v in rows.items():
            expect(r, int, "plan.rows key")
            expect(v, int, "plan.rows[]")
        settings = expect(d["settings"], dict, "plan.settings")
        for c, setting in settings.items():
            expect(c, int, "plan.settings key")
            expect_dict(setting, ("track", "overrides"), "plan.settings[]")
        done: dict[tuple[int, int], CellResult] = {}
        for pair in expect(d["done"], list, "plan.done"):
            key, result = expect(pair, list, "plan.done[]")
            done[_row_column(key)] = CellResult.from_data(result)
        return cls(
            eval_steps=expect(d["eval_steps"], int, "plan.eval_steps"),
            matrix=expect(d["matrix"], bool, "plan.matrix"),
            curve_steps=expect(d["curve_steps"], int, "plan.curve_steps"),
            rows=rows,
            settings=settings,
            started={_row_column(k) for k in expect(d["started"], list, "plan.started")},
            done=done,
            curve=[Cell.from_data(c) for c in expect(d["curve"], list, "plan.curve")],
        )

    def add_policy(self, row: int, version: int) -> None:
        self.rows.setdefault(row, version)

    def add_setting(self, column: int, setting: dict[str, Any]) -> None:
        self.settings.setdefault(column, setting)

    def add_curve_point(self, version: int, column: int, at_step: int) -> None:
        if self.curve_steps > 0:
            self.curve.append(Cell(-1, version, column, self.curve_steps, at_step))

    def wanted(self, row: int, column: int) -> bool:
        return self.matrix or row == column + 1

    def next(self) -> Cell | None:
        """The next evaluation to run: learning-curve points, then each sub-task's own policy
        (the paper's last-policy figure), then the rest of the matrix."""
        if self.curve:
            return self.curve.pop(0)
        ready = [
            (row, col)
            for row in sorted(self.rows)
            for col in sorted(self.settings)
            if self.wanted(row, col) and (row, col) not in self.started
        ]
        if not ready:
            return None
        ready.sort(key=lambda rc: (rc[0] != rc[1] + 1, rc))
        row, col = ready[0]
        self.started.add((row, col))
        return Cell(row, self.rows[row], col, self.eval_steps)

    def record(self, cell: Cell, result: CellResult) -> None:
        if cell.row >= 0:
            self.done[(cell.row, cell.column)] = result

    def requeue(self, cell: Cell) -> None:
        """Put back an evaluation that could not finish (its env or the simulator went away)."""
        if cell.row < 0:
            self.curve.insert(0, cell)
        else:
            self.started.discard((cell.row, cell.column))

    def restored(self) -> None:
        """After loading a checkpoint: evaluations that had started but not finished run again."""
        self.started = set(self.done)

    def complete(self, n_subtasks: int) -> bool:
        """Every wanted cell of an n-sub-task run is done (and no curve point waits)."""
        if self.curve:
            return False
        return all(
            (row, col) in self.done
            for row in range(n_subtasks + 1)
            for col in range(n_subtasks)
            if self.wanted(row, col)
        )


def eval_env(cell: Cell) -> str:
    """The env id a cell is evaluated on: one per cell, so a restarted evaluator reopens the
    same env afresh (``eval-r{row}-c{column}``; a curve point ``eval-v{version}``)."""
    return f"eval-r{cell.row}-c{cell.column}" if cell.row >= 0 else f"eval-v{cell.version}"


def eval_seed(seed: int, cell: Cell) -> int:
    """The world seed of a cell's env: the same for every policy on a setting, so the rows of
    a column differ only by the policy.

    :param seed: the experiment seed.
    :param cell: the evaluation.
    """
    return seed * 1009 + cell.column


def job_name(cell: Cell, track: str) -> str:
    """A cell's label in logs and recordings (``row1-v4/s0-straight``, ``curve-v2/s0-...``).

    :param cell: the evaluation.
    :param track: the track of its setting.
    """
    label = "curve" if cell.row < 0 else f"row{cell.row}"
    return f"{label}-v{cell.version}/s{cell.column}-{track}"


def _row_column(value: Any) -> tuple[int, int]:
    expect(value, tuple, "plan cell")
    if len(value) != 2:
        raise ValueError(f"plan cell: expected (row, column), got {len(value)} values")
    return expect(value[0], int, "plan cell"), expect(value[1], int, "plan cell")
