"""A-GEM, Averaged GEM (Chaudhry et al. 2019).

Same memory as GEM (M/t per sub-task). At each update one reference gradient g_ref from a sample
of the whole memory of earlier sub-tasks (fresh every ``reference_period`` updates); if
g.g_ref < 0 the gradient is projected in closed form, g~ = g - (g.g_ref / g_ref.g_ref) g_ref, so
that g~.g_ref = 0; otherwise it is left untouched.
"""

from __future__ import annotations

import torch
from torch import nn

from services.learner.strategies.base import EpisodicMemory, register
from services.learner.strategies.grads import get_flat_grad, loss_gradient, set_flat_grad


def project_agem(g: torch.Tensor, g_ref: torch.Tensor) -> torch.Tensor:
    """A-GEM's projection: ``g`` itself unless it conflicts with ``g_ref`` (negative dot product).

    :param g: the current flat gradient.
    :param g_ref: the reference gradient of the memory.
    """
    dot = torch.dot(g, g_ref)
    if dot >= 0:
        return g
    return g - (dot / torch.dot(g_ref, g_ref)) * g_ref


@register("agem")
class AGEM(EpisodicMemory):
    """Per-sub-task memories; one pooled reference gradient; closed-form projection."""

    def compute_references(self, model: nn.Module) -> torch.Tensor | None:
        batch = self.memory.sample_past(self.config.memory_batch_size)
        if batch is None:
            return None
        return loss_gradient(self.td_loss(batch).mean(), model).unsqueeze(0)

    def after_backward(self, model: nn.Module) -> None:
        refs = self.references(model)
        if refs is None:
            return
        g = get_flat_grad(model)
        projected = project_agem(g, refs[0])
        if projected is not g:
            set_flat_grad(model, projected)
            self.projections += 1
