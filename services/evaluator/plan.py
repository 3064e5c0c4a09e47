"""Which evaluations a run needs, in which order: the task x policy matrix and learning curves.

Rows of the matrix are policies: row 0 the untrained policy (version 0), row i + 1 the policy
frozen after sub-task i. Columns are sub-task settings (track + world overrides). A cell is known
once its policy and its setting are: settings arrive with sub-task start events, policies with
announcements, so the plan fills in as the run goes.

A matrix cell runs as ``eval_blocks`` blocks of ``eval_steps // eval_blocks`` steps, each on an
env opened afresh with a seed of its own (a new episode, wheel bias and start pose), so the
cell's value has a standard error. A column whose setting equals an earlier column's (a schedule
that revisits a setting) is that column's evaluation: only the first occurrence is run, and the
results read the later one's cells from it. Pure logic.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from protocol.actions import N_ACTIONS
from services.common.schedule import plain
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
    """Evaluation steps (of one block, for a matrix cell)."""
    at_step: int = 0
    """Training step of the snapshot (learning curves)."""
    block: int = 0
    """Block of a matrix cell, 0 .. ``eval_blocks - 1`` (0 for a learning-curve point)."""

    def to_data(self) -> list[int]:
        return [self.row, self.version, self.column, self.steps, self.at_step, self.block]

    @classmethod
    def from_data(cls, data: Any) -> Cell:
        """Inverse of :meth:`to_data`.

        :raises ValueError: malformed data.
        """
        return cls(*expect_record(data, (int,) * 6, "cell"))


@dataclass
class CellResult:
    """What a matrix cell's evaluation leaves: its sums and action counts over the blocks run
    so far, and each block's own sums."""

    version: int
    steps: int
    """Evaluation steps asked for, summed over the blocks."""
    stats: PhaseStats
    action_counts: list[int]
    blocks: list[PhaseStats] = field(default_factory=list)
    """Each block's sums, in block order (``stats`` is their total)."""

    @classmethod
    def first_block(cls, version: int, steps: int, stats: PhaseStats,
                    counts: list[int]) -> CellResult:  # fmt: skip
        """A cell's result after its first block (its totals are that block's, exactly).

        :param version: the policy version evaluated.
        :param steps: the block's steps asked for.
        :param stats: what the block summed.
        :param counts: the block's action counts.
        """
        return cls(version, steps, dataclasses.replace(stats), list(counts), [stats])

    def add_block(self, steps: int, stats: PhaseStats, counts: list[int]) -> None:
        """Add the next block's sums and counts to the totals.

        :param steps: the block's steps asked for.
        :param stats: what the block summed.
        :param counts: the block's action counts.
        """
        self.steps += steps
        total = self.stats
        total.sum_reward += stats.sum_reward
        total.steps += stats.steps
        total.episodes += stats.episodes
        total.terminations += stats.terminations
        self.action_counts = [a + b for a, b in zip(self.action_counts, counts, strict=True)]
        self.blocks.append(stats)

    def block_values(self) -> list[float]:
        """Each block's reward per step."""
        return [float(b.as_dict()["reward_per_step"]) for b in self.blocks]

    def standard_error(self) -> float | None:
        """Sample standard deviation of the block values over sqrt(blocks); None for one."""
        k = len(self.blocks)
        if k < 2:
            return None
        return float(np.std(self.block_values(), ddof=1) / np.sqrt(k))

    def to_data(self) -> dict[str, Any]:
        return {"version": self.version, "steps": self.steps, "stats": self.stats.to_data(),
                "action_counts": self.action_counts,
                "blocks": [b.to_data() for b in self.blocks]}  # fmt: skip

    @classmethod
    def from_data(cls, data: Any) -> CellResult:
        """Inverse of :meth:`to_data`.

        :raises ValueError: malformed data, or totals that are not the blocks' sums.
        """
        names = ("version", "steps", "stats", "action_counts", "blocks")
        d = expect_dict(data, names, "result")
        counts = expect(d["action_counts"], list, "result.action_counts")
        if len(counts) != N_ACTIONS:
            raise ValueError(f"result.action_counts: expected {N_ACTIONS}, got {len(counts)}")
        for c in counts:
            expect(c, int, "result.action_counts[]")
        blocks = [PhaseStats.from_data(b) for b in expect(d["blocks"], list, "result.blocks")]
        stats = PhaseStats.from_data(d["stats"])
        if not blocks or stats.steps != sum(b.steps for b in blocks):
            raise ValueError("result.blocks: missing, or not summing to result.stats")
        return cls(
            expect(d["version"], int, "result.version"),
            expect(d["steps"], int, "result.steps"),
            stats,
            counts,
            blocks,
        )


@dataclass
class EvalPlan:
    """The evaluations of a run.

    :param eval_steps: steps of a matrix cell (the paper's last-policy evaluation: 5,000).
    :param matrix: evaluate every policy on every setting; False: only each sub-task's own.
    :param curve_steps: steps of a learning-curve evaluation (periodic snapshots).
    :param eval_blocks: blocks a matrix cell runs as (``eval_steps`` divisible by it).
    :param eval_overrides: world overrides laid over every evaluation env's setting.
    """

    eval_steps: int
    matrix: bool = True
    curve_steps: int = 1000
    eval_blocks: int = 1
    eval_overrides: dict[str, Any] = field(default_factory=dict)
    rows: dict[int, int] = field(default_factory=dict)
    """row -> policy version."""
    settings: dict[int, dict[str, Any]] = field(default_factory=dict)
    """column -> {"track", "overrides"}."""
    started: set[tuple[int, int]] = field(default_factory=set)
    """Cells done, or whose next block runs now."""
    done: dict[tuple[int, int], CellResult] = field(default_factory=dict)
    """Cells with every block done."""
    partial: dict[tuple[int, int], CellResult] = field(default_factory=dict)
    """Cells with some blocks done, not all."""
    curve: list[Cell] = field(default_factory=list)

    def __post_init__(self) -> None:
        if self.eval_blocks < 1 or self.eval_steps % self.eval_blocks:
            raise ValueError(f"plan: {self.eval_blocks} blocks do not divide {self.eval_steps} "
                             "evaluation steps")  # fmt: skip

    @property
    def block_steps(self) -> int:
        """Steps of one block of a matrix cell."""
        return self.eval_steps // self.eval_blocks

    def to_data(self) -> dict[str, Any]:
        """The plan as plain data (int-keyed dicts and (row, column) pairs kept as such)."""
        return {
            "eval_steps": self.eval_steps,
            "matrix": self.matrix,
            "curve_steps": self.curve_steps,
            "eval_blocks": self.eval_blocks,
            "eval_overrides": dict(self.eval_overrides),
            "rows": dict(self.rows),
            "settings": dict(self.settings),
            "started": sorted(self.started),
            "done": [[key, result.to_data()] for key, result in self.done.items()],
            "partial": [[key, result.to_data()] for key, result in self.partial.items()],
            "curve": [cell.to_data() for cell in self.curve],
        }

    @classmethod
    def from_data(cls, data: Any) -> EvalPlan:
        """Inverse of :meth:`to_data`.

        :raises ValueError: malformed data, or cells whose blocks do not fit ``eval_blocks``.
        """
        names = ("eval_steps", "matrix", "curve_steps", "eval_blocks", "eval_overrides", "rows",
                 "settings", "started", "done", "partial", "curve")  # fmt: skip
        d = expect_dict(data, names, "plan")
        rows = expect(d["rows"], dict, "plan.rows")
        for r, v in rows.items():
            expect(r, int, "plan.rows key")
            expect(v, int, "plan.rows[]")
        settings = expect(d["settings"], dict, "plan.settings")
        for c, setting in settings.items():
            expect(c, int, "plan.settings key")
            expect_dict(setting, ("track", "overrides"), "plan.settings[]")
        blocks = expect(d["eval_blocks"], int, "plan.eval_blocks")
        cells: list[dict[tuple[int, int], CellResult]] = [{}, {}]
        for i, name in enumerate(("done", "partial")):
            for pair in expect(d[name], list, f"plan.{name}"):
                key, result = expect(pair, list, f"plan.{name}[]")
                cell = cells[i][_row_column(key)] = CellResult.from_data(result)
                # A done cell has every block, a partial one some but not all.
                if not (len(cell.blocks) == blocks if i == 0 else len(cell.blocks) < blocks):
                    raise ValueError(f"plan.{name}: a cell with {len(cell.blocks)} of "
                                     f"{blocks} blocks")  # fmt: skip
        done, partial = cells
        if set(done) & set(partial):
            raise ValueError("plan: a cell both done and partial")
        return cls(
            eval_steps=expect(d["eval_steps"], int, "plan.eval_steps"),
            matrix=expect(d["matrix"], bool, "plan.matrix"),
            curve_steps=expect(d["curve_steps"], int, "plan.curve_steps"),
            eval_blocks=blocks,
            eval_overrides=expect(d["eval_overrides"], dict, "plan.eval_overrides"),
            rows=rows,
            settings=settings,
            started={_row_column(k) for k in expect(d["started"], list, "plan.started")},
            done=done,
            partial=partial,
            curve=[Cell.from_data(c) for c in expect(d["curve"], list, "plan.curve")],
        )

    def add_policy(self, row: int, version: int) -> None:
        self.rows.setdefault(row, version)

    def add_setting(self, column: int, setting: dict[str, Any]) -> None:
        self.settings.setdefault(column, setting)

    def add_curve_point(self, version: int, column: int, at_step: int) -> None:
        if self.curve_steps > 0:
            self.curve.append(Cell(-1, version, column, self.curve_steps, at_step))

    def first_of(self, column: int) -> int | None:
        """The first column with ``column``'s setting (compared as plain data): the one that is
        evaluated for both. None until that column's setting and every earlier one are known
        (an earlier column may yet turn out to be the first)."""
        if any(c not in self.settings for c in range(column + 1)):
            return None
        mine = plain(self.settings[column])
        return next(c for c in range(column + 1) if plain(self.settings[c]) == mine)

    def own(self, row: int, column: int) -> bool:
        """Cell (row, column) is the policy of sub-task ``row - 1`` on that sub-task's setting
        (the paper's last-policy evaluation), ``column`` being the setting's first column."""
        return row >= 1 and self.first_of(row - 1) == column

    def wanted(self, row: int, column: int) -> bool:
        return self.matrix or self.own(row, column)

    def result(self, row: int, column: int) -> CellResult | None:
        """The finished result of policy ``row`` on column ``column``'s setting (a revisited
        setting's is its first column's), or None."""
        first = self.first_of(column)
        return None if first is None else self.done.get((row, first))

    def next(self) -> Cell | None:
        """The next evaluation to run: learning-curve points, then each sub-task's own policy
        (the paper's last-policy figure), then the rest of the matrix; a cell's blocks one at a
        time, each the next of its cell."""
        if self.curve:
            return self.curve.pop(0)
        columns = [c for c in sorted(self.settings) if self.first_of(c) == c]
        ready = [
            (row, col)
            for row in sorted(self.rows)
            for col in columns
            if self.wanted(row, col) and (row, col) not in self.started
        ]
        if not ready:
            return None
        ready.sort(key=lambda rc: (not self.own(*rc), rc))
        row, col = ready[0]
        self.started.add((row, col))
        partial = self.partial.get((row, col))
        block = 0 if partial is None else len(partial.blocks)
        return Cell(row, self.rows[row], col, self.block_steps, block=block)

    def record(self, cell: Cell, stats: PhaseStats, counts: list[int]) -> CellResult | None:
        """Take a finished block of a matrix cell (a curve point is not the plan's to keep).

        :param cell: the block evaluated.
        :param stats: what it summed.
        :param counts: its action counts.
        :returns: the cell's result once its last block is in, else None.
        :raises ValueError: the block is not the cell's next.
        """
        if cell.row < 0:
            return None
        key = (cell.row, cell.column)
        result = self.partial.pop(key, None)
        have = 0 if result is None else len(result.blocks)
        if key in self.done or cell.block != have:
            raise ValueError(f"plan: block {cell.block} of cell {key} is not its next ({have})")
        if result is None:
            result = CellResult.first_block(cell.version, cell.steps, stats, counts)
        else:
            result.add_block(cell.steps, stats, counts)
        if len(result.blocks) < self.eval_blocks:
            self.partial[key] = result
            self.started.discard(key)  # its next block is ready
            return None
        self.done[key] = result
        return result

    def requeue(self, cell: Cell) -> None:
        """Put back an evaluation that could not finish (its env or the simulator went away)."""
        if cell.row < 0:
            self.curve.insert(0, cell)
        else:
            self.started.discard((cell.row, cell.column))

    def restored(self) -> None:
        """After loading a checkpoint: evaluations that had started but not finished run again
        (a cell's blocks done are kept, the one that ran is run again)."""
        self.started = set(self.done)

    def complete(self, n_subtasks: int) -> bool:
        """Every wanted cell of an n-sub-task run is done (and no curve point waits)."""
        if self.curve:
            return False
        firsts = [self.first_of(c) for c in range(n_subtasks)]
        if None in firsts:
            return False
        return all(
            (row, col) in self.done
            for row in range(n_subtasks + 1)
            for col in set(firsts)
            if col is not None and self.wanted(row, col)
        )


def eval_env(cell: Cell) -> str:
    """The env id a cell is evaluated on: one per cell and block, so a restarted evaluator
    reopens the same env afresh (``eval-r{row}-c{column}``, block b > 0 ``...-b{b}``; a curve
    point ``eval-v{version}``)."""
    if cell.row < 0:
        return f"eval-v{cell.version}"
    block = f"-b{cell.block}" if cell.block else ""
    return f"eval-r{cell.row}-c{cell.column}{block}"


def eval_seed(seed: int, cell: Cell) -> int:
    """The world seed of a cell's env: the same for every policy on a setting, so the rows of
    a column differ only by the policy; each block of a cell has its own. Block 0's is
    ``seed * 1009 + column``; a later block's is mixed from (seed, column, block) as the
    simulator mixes its phases' seeds.

    :param seed: the experiment seed.
    :param cell: the evaluation (a matrix cell's column is its setting's first).
    """
    if cell.block == 0:
        return seed * 1009 + cell.column
    words = [seed, cell.column, cell.block]
    return int(np.random.SeedSequence(words).generate_state(1, dtype=np.uint64)[0] >> 1)


def job_name(cell: Cell, track: str) -> str:
    """A cell's label in logs and recordings (``row1-v4/s0-straight``, its block 2
    ``row1-v4/s0-straight-b2``, ``curve-v2/s0-...``).

    :param cell: the evaluation.
    :param track: the track of its setting.
    """
    label = "curve" if cell.row < 0 else f"row{cell.row}"
    block = f"-b{cell.block}" if cell.block else ""
    return f"{label}-v{cell.version}/s{cell.column}-{track}{block}"


def _row_column(value: Any) -> tuple[int, int]:
    expect(value, tuple, "plan cell")
    if len(value) != 2:
        raise ValueError(f"plan cell: expected (row, column), got {len(value)} values")
    return expect(value[0], int, "plan cell"), expect(value[1], int, "plan cell")
