"""Building an agent from its config, and the interface every agent offers."""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, Protocol

from services.learner.registry import Registry
from services.policy.observation import Observation
from services.policy.snapshot import PolicyData

if TYPE_CHECKING:  # config.py validates against AGENTS, so it cannot be imported here
    from services.learner.config import LearnerConfig


class Agent(Protocol):
    """The contract of docs/ARCHITECTURE.md "The learner library"."""

    kind: str
    max_pending: int
    """Transitions ``observe`` may hold before ``learn`` (N for act-first in N envs)."""

    @property
    def epsilon(self) -> float: ...
    @property
    def updates(self) -> int:
        """Updates made so far (``repeat_update`` per step for a deep agent)."""
        ...

    def on_subtask_start(self, index: int) -> None: ...
    def on_subtask_end(self, index: int) -> None: ...
    def on_subtask_revisit(self, index: int, earlier: int) -> None:
        """Sub-task ``index`` was recognised as a return to ``earlier`` (epsilon unchanged)."""
        ...

    def reset(self, obs: Observation) -> None: ...
    def act(self) -> int: ...
    def greedy(self) -> int: ...
    def use_env(self, index: int) -> None:
        """Reset, observe and act in training env ``index`` from now on (its own state; 0 is
        a single-env run's)."""
        ...

    def act_batch(self, envs: Sequence[int]) -> list[int]:
        """Epsilon-greedy actions on the states of ``envs``, at once; leaves the current env
        unspecified (call ``use_env`` before the next reset or observe)."""
        ...

    def step(
        self, action: int, reward: float, obs: Observation, terminated: bool, truncated: bool
    ) -> dict[str, float]:
        """``observe`` then ``learn``: one environment step learned from; its metrics."""
        ...

    def observe(
        self, action: int, reward: float, obs: Observation, terminated: bool, truncated: bool
    ) -> None:
        """Move to the step's next state and keep its transition; ``learn`` must follow before
        the next ``observe`` (``act`` in between acts with the weights from before it)."""
        ...

    def learn(self) -> dict[str, float]:
        """The updates of the observed transition, then the per-step bookkeeping (target copy,
        epsilon decay); metrics (loss or TD error, epsilon)."""
        ...

    def snapshot(self) -> PolicyData: ...
    def state_dict(self) -> dict[str, Any]: ...
    def load_state_dict(self, state: dict[str, Any]) -> None: ...


@dataclass(frozen=True)
class AgentSpec:
    """How to build the agent of one ``algorithm``.

    :param make: (config, seed) -> the agent; imports its module when called, so that listing
        the algorithms costs no torch import.
    :param strategies: True if the agent takes a replay / continual-learning method from
        :data:`services.learner.strategies.STRATEGIES`; False: it learns from the current
        transition only and its method must be "none".
    """

    make: Callable[[LearnerConfig, int], Agent]
    strategies: bool


def _qtable(config: LearnerConfig, seed: int) -> Agent:
    from services.learner.qtable import QTableAgent

    return QTableAgent(config, seed)


def _deep(config: LearnerConfig, seed: int) -> Agent:
    from services.learner.dqn import DQNAgent  # torch only for deep agents

    return DQNAgent(config, seed)


AGENTS: Registry[AgentSpec] = Registry(
    "algorithm",
    {
        "qtable": AgentSpec(_qtable, strategies=False),
        "dqn": AgentSpec(_deep, strategies=True),
        "double": AgentSpec(_deep, strategies=True),
    },
)
"""algorithm -> how to build its agent; the values ``algorithm`` may take."""


def deep_algorithms() -> tuple[str, ...]:
    """The algorithms that take a replay / continual-learning method, i.e. the deep ones: what
    a deep preset's ``algorithm`` may be switched to (the CLI's ``--algorithm``)."""
    return tuple(name for name, spec in AGENTS.items() if spec.strategies)


def make_agent(config: LearnerConfig, seed: int) -> Agent:
    """The agent ``config.algorithm`` names (validated first).

    :param config: the learner config.
    :param seed: the agent's seed (weights, exploration, replay).
    :raises ConfigError: if the config is invalid.
    """
    config.validate()
    return AGENTS[config.algorithm].make(config, seed)
