"""What a learner raises that its runner handles (in a module of its own, so that catching it
imports neither torch nor an agent)."""

from __future__ import annotations


class DivergenceError(RuntimeError):
    """The loss became NaN or infinite; the caller should fall back to its last good checkpoint."""
