"""What every service can know of the training schedule before the run starts.

The learner and the evaluator resolve the experiment document's schedule as the simulator does
(``services.common.schedule``), so that a message contradicting it (a sub-task event, a policy
announcement, a ``RunDone`` before the end) is refused, not believed. Whether its tracks and
overrides make worlds is the simulator's check, not needed here. Pure logic.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

from services.common.config_file import train_envs
from services.common.schedule import env_schedule, experiment_schedule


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

    :raises ConfigError: the schedule's structure or ``[experiment].train_envs`` is wrong
        (field named).
    """
    n_envs = train_envs(doc)
    subtasks = tuple(
        ExpectedSubtask(sub.track, sub.steps, sub.to_data().get("overrides", {}))
        for sub in env_schedule(experiment_schedule(doc), n_envs)
    )
    return ScheduleFacts(subtasks, n_envs)
