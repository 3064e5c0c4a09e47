"""NSR+, Naive Sample Rehearsal Plus (Bagus & Gepperth 2021).

Memory: the M worst-performing transitions, i.e. those of highest TD loss. At each step the buffer
is scored as its own mini-batch under the current networks (every ``nsr_rescore_period`` steps;
1 = every step) and compared with the current transition's loss: the current one enters if the
buffer has room or if its loss exceeds the buffer's lowest, which it then replaces. So the buffer
always holds the M highest-loss transitions among itself and the newcomer. Each update trains on
the current transition plus round(batch_size x replay_ratio) transitions drawn uniformly from the
buffer.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

import numpy as np
import torch

from services.learner.checks import MAX_PERIOD, check_int, check_number
from services.learner.replay import Batch, Transition, TransitionStore
from services.learner.strategies.base import Strategy, TDLoss, register

if TYPE_CHECKING:  # annotations only: the config imports the registries
    from services.learner.config import LearnerConfig


@register("nsr")
class NSRPlus(Strategy):
    """Loss-ranked rehearsal buffer mixed into every update."""

    @classmethod
    def check_config(cls, config: LearnerConfig) -> None:
        check_number("replay_ratio", config.replay_ratio, minimum=0)
        check_int("nsr_rescore_period", config.nsr_rescore_period, 1, MAX_PERIOD)

    def __init__(self, config: LearnerConfig, rng: np.random.Generator, td_loss: TDLoss) -> None:
        super().__init__(config, rng, td_loss)
        self.store = TransitionStore(config.buffer_size, self.frames)
        self.scores = np.zeros(config.buffer_size, dtype=np.float64)
        self.n_replay = round(config.batch_size * config.replay_ratio)
        self.steps = 0
        self._pending: Transition | None = None

    def on_transition(self, t: Transition) -> None:
        self._pending = t

    def _admit(self, t: Transition, current: Batch) -> None:
        store = self.store
        # Scoring is read-only: the store's own float states without a copy, no autograd
        # records; the target values of the buffer come from the store's cache (one target pass
        # per target copy, not per step), so a re-score costs one online forward of the buffer.
        with torch.inference_mode():
            if store.size and self.steps % self.config.nsr_rescore_period == 0:
                self.scores[: store.size] = self.td_loss(store.view()).double().numpy()
            loss = float(self.td_loss(current).mean())
        if store.size < store.capacity:
            self.scores[store.size] = loss
            store.put(store.size, t)
        else:
            worst = int(np.argmin(self.scores[: store.size]))
            if loss > self.scores[worst]:
                store.put(worst, t)
                self.scores[worst] = loss
        self.steps += 1

    def build_batch(self, current: Batch) -> Batch:
        if self._pending is not None:  # first update of this step: rank the newcomer
            self._admit(self._pending, current)
            self._pending = None
        if self.n_replay <= 0 or self.store.size == 0:
            return current
        replay = self.store.gather(self.rng.integers(0, self.store.size, self.n_replay))
        return Batch.cat(current, replay)

    def state_dict(self) -> dict[str, Any]:
        return {
            "store": self.store.state_dict(),
            "scores": self.scores[: self.store.size].copy(),
            "steps": self.steps,
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.store = TransitionStore.from_state_dict(state["store"], self.frames)
        n = self.store.size
        self.scores = np.zeros(self.store.capacity, dtype=np.float64)
        self.scores[:n] = np.asarray(state["scores"], dtype=np.float64)
        self.steps = int(state["steps"])
        self._pending = None
