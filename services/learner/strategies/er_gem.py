"""ER + GEM: experience replay (Lin 1992; Rolnick et al. 2019) with GEM's projection (Lopez-Paz &
Ranzato 2017, "Gradient Episodic Memory for Continual Learning", NeurIPS).

Each update trains on ER's uniform mini-batch of ``batch_size`` from a reservoir of
``buffer_size``, as ``er``; before its SGD step the gradient g is projected as GEM's: one reference
gradient per earlier sub-task's partition of a separate episodic memory (``episodic_size``
transitions split over the sub-tasks seen; ``memory_batch_size`` of a partition per gradient,
fresh every ``reference_period`` updates), and if g conflicts with any of them g <- G'v + g, v from
the dual QP with margin ``memory_strength`` (see ``gem.py``). Until a sub-task has ended the
memory holds no past and the updates are ER's.
"""

from __future__ import annotations

from services.learner.strategies.base import register
from services.learner.strategies.episodic import ProjectedReplay
from services.learner.strategies.gem import GEMProjection


@register("er-gem")
class ERGEM(ProjectedReplay):
    """ER mini-batches; GEM's projection against the episodic memory's earlier partitions."""

    projection = GEMProjection
