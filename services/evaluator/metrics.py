"""The study's metrics, accumulated from frames (docs/METRICS.md, "The paper's metrics").

- ``sum_reward``: Sigma_t, the sum of all rewards of a phase (the paper's tables sum them);
- ``episodes``: episodes begun in the phase (the last may be cut by the phase's end);
- ``mean_episode_return``: ``sum_reward / episodes``;
- ``reward_per_step``: ``sum_reward / steps``, so phases of different lengths compare.

Pure logic: the evaluator's core feeds decoded frames, de-duplicated by ``seq``.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass, field
from typing import Any

from protocol.actions import N_ACTIONS
from protocol.messages import Frame
from services.common.statefile import expect, expect_dict, expect_record


@dataclass
class EpisodeRecord:
    """One finished (or cut) episode: Sigma_e and its length, for the paper's score figure."""

    subtask: int
    episode: int
    start_step: int
    length: int
    episode_return: float
    end: str
    """``terminated`` (line lost), ``truncated`` (end of track or of the phase) or ``open``."""

    def to_data(self) -> list[Any]:
        """As plain data (a list: a long run holds many)."""
        return [self.subtask, self.episode, self.start_step, self.length, self.episode_return,
                self.end]  # fmt: skip

    @classmethod
    def from_data(cls, data: Any) -> EpisodeRecord:
        """Inverse of :meth:`to_data`.

        :raises ValueError: malformed data.
        """
        return cls(*expect_record(data, (int, int, int, int, float, str), "episode"))


@dataclass
class PhaseStats:
    """Sums over one phase's frames (training history or one evaluation)."""

    sum_reward: float = 0.0
    steps: int = 0
    episodes: int = 0
    terminations: int = 0

    def add(self, frame: Frame) -> None:
        """Count a frame: a first frame opens an episode, any other carries an action's reward."""
        if frame.first:
            self.episodes += 1
            return
        self.sum_reward += frame.reward
        self.steps += 1
        if frame.terminated:
            self.terminations += 1

    def to_data(self) -> dict[str, Any]:
        """The sums as plain data."""
        return {"sum_reward": self.sum_reward, "steps": self.steps, "episodes": self.episodes,
                "terminations": self.terminations}  # fmt: skip

    @classmethod
    def from_data(cls, data: Any) -> PhaseStats:
        """Inverse of :meth:`to_data`.

        :raises ValueError: malformed data.
        """
        d = expect_dict(data, ("sum_reward", "steps", "episodes", "terminations"), "stats")
        return cls(
            expect(d["sum_reward"], float, "stats.sum_reward"),
            expect(d["steps"], int, "stats.steps"),
            expect(d["episodes"], int, "stats.episodes"),
            expect(d["terminations"], int, "stats.terminations"),
        )

    def as_dict(self) -> dict[str, float | int]:
        return {
            "sum_reward": self.sum_reward,
            "episodes": self.episodes,
            "mean_episode_return": self.sum_reward / self.episodes if self.episodes else 0.0,
            "reward_per_step": self.sum_reward / self.steps if self.steps else 0.0,
            "steps": self.steps,
            "line_losses": self.terminations,
        }


CURVE_WINDOW = 500
"""Default training steps per window of a training curve (``[evaluator].curve_window``)."""


@dataclass
class TrainCurve:
    """A sub-task's training reward per step and line losses over consecutive windows of
    ``window`` training steps (of the frames taken, in order).

    :param window: training steps per window.
    """

    window: int = CURVE_WINDOW
    points: list[list[Any]] = field(default_factory=list)
    """``[window_end_step, reward_per_step, terminations]`` of each full window; the end step
    counts the sub-task's training steps from 1."""
    current: PhaseStats = field(default_factory=PhaseStats)
    """The window being filled."""

    def add(self, frame: Frame) -> None:
        """Count a frame (a first frame carries no step)."""
        if frame.first:
            return
        self.current.add(frame)
        if self.current.steps == self.window:
            self.points.append(self._point())
            self.current = PhaseStats()

    def as_list(self) -> list[list[Any]]:
        """Every window's point, the last partial one included (its end step says its length)."""
        return [*self.points, self._point()] if self.current.steps else list(self.points)

    def _point(self) -> list[Any]:
        w = self.current
        end = len(self.points) * self.window + w.steps
        return [end, w.sum_reward / w.steps, w.terminations]

    def to_data(self) -> dict[str, Any]:
        """The windows so far and the open one, as plain data."""
        return {"window": self.window, "points": [list(p) for p in self.points],
                "current": self.current.to_data()}  # fmt: skip

    @classmethod
    def from_data(cls, data: Any) -> TrainCurve:
        """Inverse of :meth:`to_data`.

        :raises ValueError: malformed data, or windows that do not follow each other.
        """
        d = expect_dict(data, ("window", "points", "current"), "train_curve")
        window = expect(d["window"], int, "train_curve.window")
        if window < 1:
            raise ValueError(f"train_curve.window: at least 1, got {window}")
        points = [expect_record(p, (int, float, int), "train_curve.points[]")
                  for p in expect(d["points"], list, "train_curve.points")]  # fmt: skip
        if [p[0] for p in points] != [window * (k + 1) for k in range(len(points))]:
            raise ValueError("train_curve.points: the windows do not follow each other")
        current = PhaseStats.from_data(d["current"])
        if not 0 <= current.steps < window:
            raise ValueError(f"train_curve.current: {current.steps} steps in a window of {window}")
        return cls(window, points, current)


@dataclass
class EpisodeTracker:
    """Cuts a frame stream into episodes (Sigma_e, length)."""

    episodes: list[EpisodeRecord] = field(default_factory=list)
    _current: EpisodeRecord | None = None

    def add(self, frame: Frame) -> EpisodeRecord | None:
        """Feed a frame; returns the episode it closed, if any."""
        if frame.first:
            closed = self._close("open") if self._current is not None else None
            self._current = EpisodeRecord(frame.subtask, frame.episode, frame.step, 0, 0.0, "open")
            return closed
        if self._current is None:  # joined mid-episode
            self._current = EpisodeRecord(frame.subtask, frame.episode, frame.step, 0, 0.0, "open")
        self._current.length += 1
        self._current.episode_return += frame.reward
        if frame.terminated:
            return self._close("terminated")
        if frame.truncated:
            return self._close("truncated")
        return None

    def to_data(self) -> dict[str, Any]:
        """The episodes so far and the open one, as plain data."""
        current = None if self._current is None else self._current.to_data()
        return {"episodes": [e.to_data() for e in self.episodes], "current": current}

    @classmethod
    def from_data(cls, data: Any) -> EpisodeTracker:
        """Inverse of :meth:`to_data`.

        :raises ValueError: malformed data.
        """
        d = expect_dict(data, ("episodes", "current"), "episodes")
        episodes = [EpisodeRecord.from_data(e) for e in expect(d["episodes"], list, "episodes")]
        current = None if d["current"] is None else EpisodeRecord.from_data(d["current"])
        return cls(episodes, current)

    def _close(self, end: str) -> EpisodeRecord:
        assert self._current is not None
        record = self._current
        record.end = end
        self.episodes.append(record)
        self._current = None
        return record


EPISODES_CSV_HEADER = "subtask,episode,start_step,length,return,end"


def episodes_csv(episodes: Iterable[EpisodeRecord]) -> bytes:
    """``episodes.csv``: one row per episode, in the order they ended (returns as ``repr``, so
    they read back to the same float).

    :param episodes: the training history's episodes (:attr:`EpisodeTracker.episodes`).
    """
    rows = [EPISODES_CSV_HEADER]
    rows += [
        f"{e.subtask},{e.episode},{e.start_step},{e.length},{e.episode_return!r},{e.end}"
        for e in episodes
    ]
    return ("\n".join(rows) + "\n").encode()


@dataclass
class ActionCounts:
    """How often each of the 9 actions was chosen (the paper's action-frequency figure)."""

    counts: list[int] = field(default_factory=lambda: [0] * N_ACTIONS)

    def add(self, action: int) -> None:
        self.counts[action] += 1
