"""GEM, Gradient Episodic Memory (Lopez-Paz & Ranzato 2017).

Memory: M transitions split over the sub-tasks seen (M/t each, reservoir-sampled within a sub-task).
At each update: one reference gradient g_k per earlier sub-task (the TD loss of a sample of its
partition; fresh every ``reference_period`` updates); if the current gradient g has a negative dot
product with any g_k, it is replaced by g~ = G'v + g, v solving the dual QP (quadprog)

    min_v  1/2 v'GG'v + g'G'v   subject to  v >= margin   (margin = memory strength, 0.5)

as in the authors' ``project2cone2`` (including its 1e-3 ridge on GG'). The dual's KKT conditions
give G g~ >= 0: the projected step does not increase any earlier sub-task's loss to first order.
The margin on v is equivalent to the primal min_z 1/2 |z - g|^2 - margin 1'Gz subject to Gz >= 0,
i.e. it also pulls the step toward the memories' gradients.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np
import quadprog
import torch
from torch import nn

from services.learner.checks import check_number
from services.learner.replay import PartitionedMemory
from services.learner.strategies.base import register
from services.learner.strategies.episodic import EpisodicStrategy, Projection
from services.learner.strategies.grads import loss_gradient

if TYPE_CHECKING:  # annotations only: the config imports the registries
    from services.learner.config import LearnerConfig


def project_gem(
    g: np.ndarray, memories: np.ndarray, margin: float, eps: float = 1e-3
) -> np.ndarray:
    """GEM's projection of gradient ``g`` (P,) against memory gradients ``memories`` (k, P).

    :param g: the current gradient.
    :param memories: one reference gradient per row.
    :param margin: the lower bound on the dual variables (memory strength).
    :param eps: ridge added to GG' so the QP is strictly convex (the authors' 1e-3).
    :returns: g~ = G'v + g, float64.
    """
    g64 = np.asarray(g, dtype=np.float64)
    mem = np.asarray(memories, dtype=np.float64)
    k = mem.shape[0]
    gram = mem @ mem.T
    gram = 0.5 * (gram + gram.T) + eps * np.eye(k)
    linear = -(mem @ g64)
    v = quadprog.solve_qp(gram, linear, np.eye(k), np.full(k, float(margin)))[0]
    projected: np.ndarray = mem.T @ v + g64
    return projected


class GEMProjection(Projection):
    """GEM's rule (Lopez-Paz & Ranzato 2017): one reference gradient per earlier sub-task's
    partition; the QP projection when the gradient conflicts with any of them."""

    @classmethod
    def check_config(cls, config: LearnerConfig) -> None:
        check_number("memory_strength", config.memory_strength, minimum=0)

    def references(self, memory: PartitionedMemory, model: nn.Module) -> torch.Tensor | None:
        past = memory.past()
        if not past:
            return None
        refs = []
        for part in past:
            batch = memory.sample_partition(part, self.config.memory_batch_size)
            refs.append(loss_gradient(self.td_loss(batch).mean(), model))
        return torch.stack(refs)

    def project(self, g: torch.Tensor, refs: torch.Tensor) -> torch.Tensor | None:
        if not bool((refs @ g < 0).any()):
            return None
        projected = project_gem(g.numpy(), refs.numpy(), self.config.memory_strength)
        return torch.from_numpy(projected)


@register("gem")
class GEM(EpisodicStrategy):
    """Per-sub-task memories; the update's gradient is projected when it conflicts with one."""

    projection = GEMProjection
