"""What every service can know of the training schedule before the run starts.

The simulator owns the schedule (``services.simulator.settings``); the learner and the evaluator
resolve the same experiment document the same way, so that a message contradicting the schedule
(a sub-task event, a policy announcement, a ``RunDone`` before the end) is refused, not believed.
Pure logic.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any


@dataclass(frozen=True)
class ExpectedSubtask:
    """One sub-task as a training env runs it (its steps already divided among the envs)."""

    track: str
    steps: int
    overrides: dict[str, Any] = field(default_factory=dict)
    """As the simulator's sub-task events carry them (plain data: lists, not tuples)."""


@dataclass(frozen=True)
class ScheduleFacts:
    """The schedule of the run's training envs.

    :param subtasks: the sub-tasks, as each training env runs them.
    :param train_envs: training envs acting in step (the learner learns from all of them).
    """

    subtasks: tuple[ExpectedSubtask, ...]
    train_envs: int = 1

    @property
    def count(self) -> int:
        return len(self.subtasks)

    def start_step(self, index: int) -> int:
        """A training env's ``step`` when sub-task ``index`` starts (``index == count``: the
        schedule's end)."""
        return sum(sub.steps for sub in self.subtasks[:index])

    def end_step(self, index: int) -> int:
        """The learner's step count once it has learned from sub-task ``index``'s last frame
        (every env's steps)."""
        return self.train_envs * self.start_step(index + 1)

    @property
    def total_steps(self) -> int:
        """The learner's step count at the schedule's end."""
        return self.end_step(self.count - 1)


def schedule_facts(doc: Mapping[str, Any]) -> ScheduleFacts:
    """The schedule of an experiment document, resolved as the simulator resolves it.

    :raises ConfigError: the simulator's part of the document is wrong (field named).
    """
    from services.simulator.settings import resolve  # the simulator owns schedules

    sim = resolve(dict(doc))
    subtasks = tuple(
        ExpectedSubtask(sub.track, sub.steps, sub.to_data().get("overrides", {}))
        for sub in sim.env_schedule().subtasks
    )
    return ScheduleFacts(subtasks, sim.train_envs)
