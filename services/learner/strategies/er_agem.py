"""ER + A-GEM: experience replay (Lin 1992; Rolnick et al. 2019) with A-GEM's projection
(Chaudhry et al. 2019, "Efficient Lifelong Learning with A-GEM", ICLR).

Each update trains on ER's uniform mini-batch of ``batch_size`` from a reservoir of
``buffer_size``, as ``er``; before its SGD step the gradient g is projected as A-GEM's: one
reference gradient g_ref from a sample of ``memory_batch_size`` transitions of a separate episodic
memory (``episodic_size`` transitions split over the sub-tasks seen, earlier sub-tasks only; fresh
every ``reference_period`` updates), and if g.g_ref < 0, g <- g - (g.g_ref / g_ref.g_ref) g_ref.
Until a sub-task has ended the memory holds no past and the updates are ER's.
"""

from __future__ import annotations

from services.learner.strategies.agem import AGEMProjection
from services.learner.strategies.base import register
from services.learner.strategies.episodic import ProjectedReplay


@register("er-agem")
class ERAGEM(ProjectedReplay):
    """ER mini-batches; A-GEM's projection against the episodic memory."""

    projection = AGEMProjection
