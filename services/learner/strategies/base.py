"""The hooks every replay / continual-learning method implements, and the registry of methods.

An agent drives a strategy like this at every environment step (Avalanche-style, but flat)::

    strategy.on_transition(t)                 # store / score the new transition
    for _ in range(repeat_update):
        batch = strategy.build_batch(current) # what to train on: current, replayed, or both
        loss = td_loss(batch).mean()
        extra = strategy.penalty(model, batch)  # a regulariser's term, or None
        if extra is not None: loss = loss + extra
        loss.backward()
        strategy.after_backward(model)        # may project model's gradients in place
        optimizer.step()

and calls ``on_subtask_start(index)`` / ``on_subtask_end(index, model)`` at the known sub-task
onsets (and ``on_subtask_revisit(index, earlier)`` when a detected sub-task is recognised as an
earlier one). A method is one file in this package defining a :class:`Strategy` subclass
decorated with ``@register("name")``, which checks its own config
(:meth:`Strategy.check_config`, and :attr:`Strategy.settings` for keys of its own);
docs/METHODS.md walks through ``ewc.py``.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import TYPE_CHECKING, Any, ClassVar, TypeVar

import numpy as np
import torch
from torch import nn

from services.learner.registry import Registry
from services.learner.replay import Batch, Transition

if TYPE_CHECKING:  # annotations only: the config imports the registries
    from services.learner.config import LearnerConfig

TDLoss = Callable[[Batch], torch.Tensor]
"""Per-sample TD losses (B,) of a batch under the agent's current networks, differentiable with
respect to the online network's parameters."""


class Strategy:
    """A replay / continual-learning method; the base class trains on the current transition.

    :param config: the learner config (buffer size, batch size, method parameters).
    :param rng: the agent's generator (shared so that the whole agent is one seeded stream).
    :param td_loss: the agent's per-sample TD loss.
    """

    name = "base"
    settings: ClassVar[type[Any] | None] = None
    """A dataclass of the config keys this method adds (names, types and defaults), or None; its
    values are in ``config.method_settings``. Existing methods' keys are LearnerConfig fields."""

    @classmethod
    def check_config(cls, config: LearnerConfig) -> None:
        """Check the method's own config fields and settings (the config checked the rest).

        :raises ConfigError: naming the bad field.
        """

    def __init__(self, config: LearnerConfig, rng: np.random.Generator, td_loss: TDLoss) -> None:
        self.config = config
        self.rng = rng
        self.td_loss = td_loss
        self.frames = config.frame_stack

    def on_subtask_start(self, index: int) -> None:
        """Sub-task ``index`` (0-based) begins."""

    def on_subtask_revisit(self, index: int, earlier: int) -> None:
        """Sub-task ``index``, begun at the last detected shift, was recognised as a return to
        sub-task ``earlier`` (``[learner] recognise``): a method with a memory per sub-task
        folds ``index``'s into ``earlier``'s and goes on filling that one."""

    def on_transition(self, t: Transition) -> None:
        """A new transition arrived (once per environment step, before any update)."""

    def build_batch(self, current: Batch) -> Batch:
        """The batch of one update (called ``repeat_update`` times per step)."""
        return current

    def penalty(self, model: nn.Module, batch: Batch) -> torch.Tensor | None:
        """An extra loss term for this update, added to the mean TD loss of ``batch`` before
        backward (a regulariser on ``model``, the online network), or None for none."""
        return None

    def after_backward(self, model: nn.Module) -> None:
        """Gradients of the update's loss are in ``model``'s ``.grad``; adjust them in place."""

    def on_subtask_end(self, index: int, model: nn.Module) -> None:
        """Sub-task ``index`` ended; ``model`` is the online network as it learned the sub-task
        (read it, e.g. for importance weights and anchors, but leave it and its ``.grad``
        unchanged), and :meth:`memory_sample` gives the method's recent data."""

    def memory_sample(self, n: int) -> Batch | None:
        """Up to ``n`` transitions of the method's memory, chosen without drawing from the
        agent's generator (so that reading the memory does not change the run), or None for a
        method without one."""
        return None

    def state_dict(self) -> dict[str, Any]:
        """The method's memory and counters (plain dicts of arrays and ints)."""
        return {}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Restore :meth:`state_dict`."""


STRATEGIES: Registry[type[Strategy]] = Registry("method")
"""method name -> Strategy class (filled by ``@register`` as the method modules are imported);
the values ``method`` may take."""

S = TypeVar("S", bound=type[Strategy])


def register(name: str) -> Callable[[S], S]:
    """Class decorator: add a strategy to :data:`STRATEGIES` under ``name``."""

    def deco(cls: S) -> S:
        STRATEGIES.add(name, cls)
        cls.name = name
        return cls

    return deco
