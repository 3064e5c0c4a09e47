"""Experience replay (Lin 1992; Mnih et al. 2015): a reservoir-sampled buffer of M transitions,
each update trains on a uniform random mini-batch of it (the current transition is offered to the
buffer first, so it can be drawn)."""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

import numpy as np

from services.common.config_file import ConfigError
from services.learner.replay import Batch, ReservoirBuffer, Transition
from services.learner.strategies.base import Strategy, TDLoss, register

if TYPE_CHECKING:  # annotations only: the config imports the registries
    from services.learner.config import LearnerConfig


@register("er")
class ExperienceReplay(Strategy):
    """Reservoir buffer of ``buffer_size``; mini-batches of ``batch_size`` with replacement."""

    @classmethod
    def check_config(cls, config: LearnerConfig) -> None:
        if config.buffer_size < config.batch_size:
            raise ConfigError.of_field(
                "buffer_size",
                f"{config.buffer_size} is smaller than batch_size {config.batch_size}",
            )

    def __init__(self, config: LearnerConfig, rng: np.random.Generator, td_loss: TDLoss) -> None:
        super().__init__(config, rng, td_loss)
        self.buffer = ReservoirBuffer(config.buffer_size, self.frames, rng)

    def on_transition(self, t: Transition) -> None:
        self.buffer.add(t)

    def build_batch(self, current: Batch) -> Batch:
        return self.buffer.sample(self.config.batch_size)

    def memory_sample(self, n: int) -> Batch | None:
        """Up to ``n`` stored transitions, evenly spaced over the buffer's slots."""
        size = self.buffer.store.size
        if size == 0:
            return None
        idx = np.unique(np.linspace(0, size - 1, min(n, size)).astype(np.int64))
        return self.buffer.store.gather(idx)

    def state_dict(self) -> dict[str, Any]:
        return {"buffer": self.buffer.state_dict()}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.buffer.load_state_dict(state["buffer"])
