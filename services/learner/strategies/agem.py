"""A-GEM, Averaged GEM (Chaudhry et al. 2019).

Same memory as GEM (M/t per sub-task). At each update one reference gradient g_ref from a sample
of the whole memory of earlier sub-tasks (fresh every ``reference_period`` updates); if
g.g_ref < 0 the gradient is projected in closed form, g~ = g - (g.g_ref / g_ref.g_ref) g_ref, so
that g~.g_ref = 0; otherwise it is left untouched.
"""

from __future__ import annotations

import torch
from torch import nn

from services.learner.replay import PartitionedMemory
from services.learner.strategies.base import register
from services.learner.strategies.episodic import EpisodicStrategy, Projection
from services.learner.strategies.grads import loss_gradient


def project_agem(g: torch.Tensor, g_ref: torch.Tensor) -> torch.Tensor:
    """A-GEM's projection: ``g`` itself unless it conflicts with ``g_ref`` (negative dot product).

    :param g: the current flat gradient.
    :param g_ref: the reference gradient of the memory.
    """
    dot = torch.dot(g, g_ref)
    if dot >= 0:
        return g
    return g - (dot / torch.dot(g_ref, g_ref)) * g_ref


class AGEMProjection(Projection):
    """A-GEM's rule (Chaudhry et al. 2019): one reference gradient of a sample of the whole
    earlier memory pooled; the closed-form projection when the gradient conflicts with it."""

    def references(self, memory: PartitionedMemory, model: nn.Module) -> torch.Tensor | None:
        batch = memory.sample_past(self.config.memory_batch_size)
        if batch is None:
            return None
        return loss_gradient(self.td_loss(batch).mean(), model).unsqueeze(0)

    def project(self, g: torch.Tensor, refs: torch.Tensor) -> torch.Tensor | None:
        projected = project_agem(g, refs[0])
        return None if projected is g else projected


@register("agem")
class AGEM(EpisodicStrategy):
    """Per-sub-task memories; one pooled reference gradient; closed-form projection."""

    projection = AGEMProjection
