"""The episodic memory of the gradient-projection methods: GEM, A-GEM and their ER variants.

The memory holds M transitions split over the sub-tasks seen (M/t each, :class:`PartitionedMemory`),
a partition opened at each known onset; before an update's SGD step the method's reference
gradients of the earlier sub-tasks' partitions (fresh every ``reference_period`` updates, reused in
between) decide whether and how the update's gradient is projected. :class:`EpisodicMemory` keeps
that bookkeeping and a :class:`Projection` says which references a method takes and how it
projects; a strategy holds one of each. GEM and A-GEM train on the current transition with a
memory of ``buffer_size``; ER + GEM and ER + A-GEM train on ER's replay mini-batch and keep a
separate memory of ``episodic_size``.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, ClassVar

import numpy as np
import torch
from torch import nn

from services.common.config_file import ConfigError
from services.learner.checks import MAX_MEMORY, MAX_PERIOD, check_int
from services.learner.replay import PartitionedMemory, Transition
from services.learner.strategies.base import Strategy, TDLoss
from services.learner.strategies.er import ExperienceReplay
from services.learner.strategies.grads import get_flat_grad, set_flat_grad

if TYPE_CHECKING:  # annotations only: the config imports the registries
    from services.learner.config import LearnerConfig


class Projection:
    """A method's rule: its reference gradients of the memory and its projection against them.

    :param config: the learner config (``memory_batch_size`` and the rule's own fields).
    :param td_loss: the agent's per-sample TD loss.
    """

    @classmethod
    def check_config(cls, config: LearnerConfig) -> None:
        """Check the rule's own config fields.

        :raises ConfigError: naming the bad field.
        """

    def __init__(self, config: LearnerConfig, td_loss: TDLoss) -> None:
        self.config = config
        self.td_loss = td_loss

    def references(self, memory: PartitionedMemory, model: nn.Module) -> torch.Tensor | None:
        """Fresh reference gradients (k, P) of ``memory``, or None while it holds no past."""
        raise NotImplementedError

    def project(self, g: torch.Tensor, refs: torch.Tensor) -> torch.Tensor | None:
        """The projected flat gradient of ``g`` (P,) against ``refs`` (k, P), or None to leave
        ``g`` as it is."""
        raise NotImplementedError


def check_memory(config: LearnerConfig, field: str, size: Any) -> None:
    """Check the episodic memory's fields: its size ``size`` (config key ``field``), and
    ``memory_batch_size`` and ``reference_period``.

    :raises ConfigError: naming the bad field.
    """
    if not isinstance(size, int) or isinstance(size, bool) or not 3 <= size <= MAX_MEMORY:
        raise ConfigError.of_field(
            field,
            f"must be an integer in 3..{MAX_MEMORY} (the memory is split over the sub-tasks "
            f"seen), got {size!r}",
        )
    check_int("memory_batch_size", config.memory_batch_size, 0, 4096)
    check_int("reference_period", config.reference_period, 1, MAX_PERIOD)


class EpisodicMemory:
    """The memory, its cached reference gradients and the count of projected updates.

    :param size: M, transitions over all sub-tasks.
    :param config: the learner config (``frame_stack``, ``reference_period``).
    :param rng: the agent's generator (slot choices, shrinking, reference samples).
    :param projection: the method's rule.
    """

    def __init__(
        self, size: int, config: LearnerConfig, rng: np.random.Generator, projection: Projection
    ) -> None:
        self.memory = PartitionedMemory(size, config.frame_stack, rng)
        self.period = config.reference_period
        self.projection = projection
        self.projections = 0
        self._refs: torch.Tensor | None = None
        self._ref_age = 0

    def open(self, index: int) -> None:
        """Sub-task ``index`` begins: its partition opens."""
        self.memory.open(index)
        self._refs = None  # the set of past sub-tasks changed

    def merge(self, index: int, earlier: int) -> None:
        """Sub-task ``index`` is a return to ``earlier``: fold its partition into that one."""
        self.memory.merge(index, earlier)
        self._refs = None

    def add(self, t: Transition) -> None:
        """Offer ``t`` to the current sub-task's partition."""
        self.memory.add(t)

    def compute_references(self, model: nn.Module) -> torch.Tensor | None:
        """Fresh reference gradients (k, P), or None while the memory holds no past."""
        return self.projection.references(self.memory, model)

    def references(self, model: nn.Module) -> torch.Tensor | None:
        """The reference gradients for this update: recomputed when ``reference_period`` updates
        have used them (every update at period 1), else the cached ones."""
        if self._refs is None or self._ref_age >= self.period:
            self._refs = self.compute_references(model)
            self._ref_age = 0
        self._ref_age += 1
        return self._refs

    def after_backward(self, model: nn.Module) -> None:
        """Project ``model``'s ``.grad`` in place if the rule says so, counting it."""
        refs = self.references(model)
        if refs is None:
            return
        projected = self.projection.project(get_flat_grad(model), refs)
        if projected is not None:
            set_flat_grad(model, projected)
            self.projections += 1

    def state_dict(self) -> dict[str, Any]:
        return {
            "memory": self.memory.state_dict(),
            "projections": self.projections,
            "refs": None if self._refs is None else self._refs.numpy().copy(),
            "ref_age": self._ref_age,
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.memory.load_state_dict(state["memory"])
        self.projections = int(state["projections"])
        refs = state["refs"]
        self._refs = None if refs is None else torch.from_numpy(np.asarray(refs, np.float32))
        self._ref_age = int(state["ref_age"])


class EpisodicStrategy(Strategy):
    """GEM and A-GEM: train on the current transition; the memory is ``buffer_size`` long."""

    projection: ClassVar[type[Projection]]

    @classmethod
    def check_config(cls, config: LearnerConfig) -> None:
        check_memory(config, "buffer_size", config.buffer_size)
        cls.projection.check_config(config)

    def __init__(self, config: LearnerConfig, rng: np.random.Generator, td_loss: TDLoss) -> None:
        super().__init__(config, rng, td_loss)
        self.episodic = EpisodicMemory(
            config.buffer_size, config, rng, self.projection(config, td_loss)
        )

    def on_subtask_start(self, index: int) -> None:
        self.episodic.open(index)

    def on_subtask_revisit(self, index: int, earlier: int) -> None:
        self.episodic.merge(index, earlier)

    def on_transition(self, t: Transition) -> None:
        self.episodic.add(t)

    def after_backward(self, model: nn.Module) -> None:
        self.episodic.after_backward(model)

    def state_dict(self) -> dict[str, Any]:
        return self.episodic.state_dict()

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.episodic.load_state_dict(state)


@dataclass(frozen=True)
class EpisodicSettings:
    """The ER variants' own config key (flat in TOML beside the learner fields)."""

    episodic_size: int = 1_000
    """M of the episodic memory, split over the sub-tasks seen, besides ER's ``buffer_size``
    reservoir (GEM's and A-GEM's papers' and presets' 1,000)."""


class ProjectedReplay(ExperienceReplay):
    """ER + GEM and ER + A-GEM: each update trains on ER's replay mini-batch and its gradient is
    projected against an episodic memory of ``episodic_size``, kept beside ER's buffer."""

    settings = EpisodicSettings
    projection: ClassVar[type[Projection]]

    @classmethod
    def check_config(cls, config: LearnerConfig) -> None:
        super().check_config(config)
        size = EpisodicSettings(**config.method_settings).episodic_size
        check_memory(config, "episodic_size", size)
        cls.projection.check_config(config)

    def __init__(self, config: LearnerConfig, rng: np.random.Generator, td_loss: TDLoss) -> None:
        super().__init__(config, rng, td_loss)
        size = EpisodicSettings(**config.method_settings).episodic_size
        self.episodic = EpisodicMemory(size, config, rng, self.projection(config, td_loss))

    def on_subtask_start(self, index: int) -> None:
        self.episodic.open(index)

    def on_subtask_revisit(self, index: int, earlier: int) -> None:
        self.episodic.merge(index, earlier)

    def on_transition(self, t: Transition) -> None:
        super().on_transition(t)
        self.episodic.add(t)

    def after_backward(self, model: nn.Module) -> None:
        self.episodic.after_backward(model)

    def state_dict(self) -> dict[str, Any]:
        return {**super().state_dict(), **self.episodic.state_dict()}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        super().load_state_dict(state)
        self.episodic.load_state_dict(state)
