"""Online EWC, Elastic Weight Consolidation (Kirkpatrick et al. 2017) in its online form (Schwarz
et al. 2018, "Progress & Compress"), on DQN + ER.

Replay is ER's (a reservoir of ``buffer_size``, mini-batches of ``batch_size``). Each update's loss
gains a quadratic penalty holding every weight near its value at the last sub-task's end, in
proportion to its importance F_i (a diagonal Fisher information):

    penalty = lambda/2 * sum_i F_i (theta_i - theta*_i)^2

At each sub-task's end: theta* <- the online weights; F_new = the mean over ``ewc_samples``
buffer transitions of the squared gradient of each one's TD loss (the empirical Fisher, one
transition at a time); F <- ewc_gamma * F + F_new (online EWC: one running F and one anchor instead
of one per sub-task; ewc_gamma = 1 sums the sub-tasks' Fishers). The transitions are evenly spaced
over the buffer rather than drawn, so that computing F leaves the agent's random stream alone.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np
import torch
from torch import nn

from services.common.config_file import ConfigError
from services.learner.checks import check_int, check_number
from services.learner.replay import Batch
from services.learner.strategies.base import TDLoss, register
from services.learner.strategies.er import ExperienceReplay
from services.learner.strategies.grads import loss_gradient, parameters

if TYPE_CHECKING:  # annotations only: the config imports the registries
    from services.learner.config import LearnerConfig


@dataclass(frozen=True)
class EWCSettings:
    """EWC's own config keys (flat in TOML beside the learner fields)."""

    ewc_lambda: float = 100.0
    """lambda, the penalty's strength (0 = plain DQN + ER). Not a paper value: to be tuned."""
    ewc_gamma: float = 1.0
    """Online EWC's decay of the earlier Fisher at each sub-task's end, in [0, 1]."""
    ewc_samples: int = 256
    """Buffer transitions per Fisher estimate."""


@register("ewc")
class OnlineEWC(ExperienceReplay):
    """ER mini-batches plus the online-EWC penalty on the online network."""

    settings = EWCSettings

    @classmethod
    def check_config(cls, config: LearnerConfig) -> None:
        super().check_config(config)
        ewc = EWCSettings(**config.method_settings)
        check_number("ewc_lambda", ewc.ewc_lambda, minimum=0)
        gamma = check_number("ewc_gamma", ewc.ewc_gamma)
        if not 0 <= gamma <= 1:
            raise ConfigError.of_field("ewc_gamma", f"must be in [0, 1], got {gamma}")
        check_int("ewc_samples", ewc.ewc_samples, 1, 100_000)

    def __init__(self, config: LearnerConfig, rng: np.random.Generator, td_loss: TDLoss) -> None:
        super().__init__(config, rng, td_loss)
        self.ewc = EWCSettings(**config.method_settings)
        self.fisher: torch.Tensor | None = None
        """The running diagonal Fisher (P,), None before the first sub-task's end."""
        self.anchor: torch.Tensor | None = None
        """theta*, the online weights (P,) at the last sub-task's end."""

    def penalty(self, model: nn.Module, batch: Batch) -> torch.Tensor | None:
        if self.fisher is None or self.anchor is None or self.ewc.ewc_lambda == 0:
            return None
        theta = torch.cat([p.reshape(-1) for p in parameters(model)])
        return 0.5 * self.ewc.ewc_lambda * (self.fisher * (theta - self.anchor) ** 2).sum()

    def on_subtask_end(self, index: int, model: nn.Module) -> None:
        sample = self.memory_sample(self.ewc.ewc_samples)
        if sample is None:
            return
        # no sources: the target values are recomputed, not cached in the buffer's slots, so
        # the estimate leaves the cache as the updates would have found it
        sample = dataclasses.replace(sample, sources=())
        fisher_new = fisher_diagonal(self.td_loss, model, sample)
        self.fisher = (
            fisher_new if self.fisher is None else self.ewc.ewc_gamma * self.fisher + fisher_new
        )
        self.anchor = torch.cat([p.detach().reshape(-1) for p in parameters(model)]).clone()

    def state_dict(self) -> dict[str, Any]:
        return {
            **super().state_dict(),
            "fisher": None if self.fisher is None else self.fisher.numpy().copy(),
            "anchor": None if self.anchor is None else self.anchor.numpy().copy(),
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        super().load_state_dict(state)
        self.fisher = _tensor(state["fisher"])
        self.anchor = _tensor(state["anchor"])


def fisher_diagonal(td_loss: TDLoss, model: nn.Module, batch: Batch) -> torch.Tensor:
    """The empirical diagonal Fisher (P,): the mean over ``batch``'s transitions of the squared
    gradient of each one's TD loss, by ``model``'s parameters (its ``.grad`` untouched).

    :param td_loss: per-sample losses (B,) of a batch, differentiable in ``model``.
    :param model: the network whose parameters are weighed.
    :param batch: the transitions.
    """
    total: torch.Tensor | None = None
    n = len(batch)
    for i in range(n):
        one = Batch(
            batch.obs[i : i + 1],
            batch.actions[i : i + 1],
            batch.rewards[i : i + 1],
            batch.next_obs[i : i + 1],
            batch.terminated[i : i + 1],
        )
        g2 = loss_gradient(td_loss(one).mean(), model) ** 2
        total = g2 if total is None else total + g2
    if total is None:
        raise ValueError("fisher_diagonal: empty batch")
    return total / n


def _tensor(value: Any) -> torch.Tensor | None:
    return None if value is None else torch.from_numpy(np.asarray(value, np.float32).copy())
