"""``metrics.csv``: the run's training and evaluation curves as one tidy table, written as the run
goes (docs/METRICS.md, "metrics.csv").

One row per observation; ``kind`` says which, and the columns that do not apply to a kind are
empty:

- ``train``: a window of ``[evaluator].curve_window`` training steps closed (or cut by the
  sub-task's end): its reward per step and line losses;
- ``learner``: the learner's periodic statistics: epsilon, loss, steps per second;
- ``episode``: a training episode ended: its return, length and how it ended;
- ``curve``: a periodic snapshot's greedy evaluation (the learning curve);
- ``matrix``: a cell of the task x policy matrix finished (a policy on a setting).

The evaluator's core, which sees all of it, builds each row with the functions here and hands
it to :class:`MetricsCsv` (file I/O only, no Zenoh). Each row is flushed as written (a crashed
run keeps its rows); :meth:`MetricsCsv.offset` is what the core's state file keeps, and a
resumed core cuts the file back to it, so that the rows it writes again are not doubled.
"""

from __future__ import annotations

import csv
import io
import math
from collections.abc import Mapping
from pathlib import Path
from typing import IO, Any

from protocol.messages import LearnerStats, PolicyAnnounce
from services.evaluator.metrics import EpisodeRecord, PhaseStats

METRICS = "metrics.csv"
"""The file's name in the run directory."""

COLUMNS = (
    "kind", "step", "subtask", "track", "reward_per_step", "line_losses", "epsilon", "loss",
    "steps_per_s", "episode", "episode_return", "episode_length", "episode_end",
    "policy_version", "setting", "eval_steps",
)  # fmt: skip
"""The header, in order (docs/METRICS.md describes each column)."""
KINDS = ("train", "learner", "episode", "curve", "matrix")

Row = Mapping[str, Any]
"""Column -> value; absent columns are left empty."""


def train_row(step: int, subtask: int, track: str, point: list[Any]) -> dict[str, Any]:
    """A training window's row.

    :param step: the training env's step at the window's end.
    :param point: the window's ``[end_step, reward_per_step, line_losses]`` (``TrainCurve``).
    """
    return {"kind": "train", "step": step, "subtask": subtask, "track": track,
            "reward_per_step": float(point[1]), "line_losses": int(point[2])}  # fmt: skip


def learner_row(stats: LearnerStats, track: str) -> dict[str, Any]:
    """The learner's periodic statistics' row."""
    return {"kind": "learner", "step": stats.step, "subtask": stats.subtask, "track": track,
            "epsilon": stats.epsilon, "loss": stats.loss,
            "steps_per_s": stats.steps_per_s}  # fmt: skip


def episode_row(episode: EpisodeRecord, track: str) -> dict[str, Any]:
    """A finished training episode's row (``step`` is its last step)."""
    return {"kind": "episode", "step": episode.start_step + episode.length,
            "subtask": episode.subtask, "track": track, "episode": episode.episode,
            "episode_return": episode.episode_return, "episode_length": episode.length,
            "episode_end": episode.end}  # fmt: skip


def eval_row(kind: str, policy: PolicyAnnounce, setting: int, track: str,
             stats: PhaseStats) -> dict[str, Any]:  # fmt: skip
    """A finished evaluation's row: a learning-curve point or a matrix cell (its blocks summed).

    :param kind: ``curve`` or ``matrix``.
    :param policy: the announcement of the policy evaluated (its version, step and sub-task).
    :param setting: the sub-task whose setting it was evaluated on.
    :param track: that setting's track.
    :param stats: what the evaluation summed.
    """
    s = stats.as_dict()
    return {"kind": kind, "step": policy.step, "subtask": policy.subtask, "track": track,
            "reward_per_step": float(s["reward_per_step"]), "line_losses": int(s["line_losses"]),
            "policy_version": policy.version, "setting": setting,
            "eval_steps": int(s["steps"])}  # fmt: skip


def row_text(row: Row) -> str:
    """One CSV line of ``row`` (floats as ``repr``, so they read back to the same value).

    :raises ValueError: an unknown kind or column.
    """
    if row.get("kind") not in KINDS:
        raise ValueError(f"metrics row: kind {row.get('kind')!r} is not one of {KINDS}")
    unknown = set(row) - set(COLUMNS)
    if unknown:
        raise ValueError(f"metrics row: unknown columns {sorted(unknown)}")
    buf = io.StringIO()
    csv.writer(buf, lineterminator="\n").writerow(_cell(row.get(c)) for c in COLUMNS)
    return buf.getvalue()


def _cell(value: Any) -> str:
    if value is None:
        return ""
    if isinstance(value, float):
        return repr(value) if math.isfinite(value) else ""
    return str(value)


HEADER = (",".join(COLUMNS) + "\n").encode()


class MetricsCsv:
    """``metrics.csv`` in a run directory, appended to.

    :param path: the file.
    :param resume_at: the byte offset the run goes on from: 0 for a run that starts (the file
        begun afresh), a resumed run's state file's offset (the rows after it cut), or None to
        keep the file as it is (a state file of a build that kept no offset).
    """

    def __init__(self, path: Path, resume_at: int | None = 0) -> None:
        self.path = path
        path.parent.mkdir(parents=True, exist_ok=True)
        self._file: IO[bytes] = path.open("a+b")
        size = self._file.seek(0, io.SEEK_END)
        if resume_at is not None and resume_at < size:
            # The rows after the offset come again from the frames after the state file.
            self._file.truncate(max(resume_at, 0))
            size = self._file.seek(0, io.SEEK_END)
        if size == 0:
            self._file.write(HEADER)
            self._file.flush()

    def write(self, row: Row) -> None:
        """Append one row and flush it."""
        self._file.write(row_text(row).encode())
        self._file.flush()

    def offset(self) -> int:
        """The file's length now (what a state file keeps, to resume from)."""
        return self._file.tell()

    def close(self) -> None:
        self._file.close()
