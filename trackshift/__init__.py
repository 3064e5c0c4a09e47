"""trackshift: a distributed testbed for continual reinforcement learning.

Importing the package registers the gymnasium env ``trackshift/LineFollower-v0`` (gymnasium's
registry only: no torch, no Zenoh, the env's own modules imported when one is made). The policy API
is imported on first use, so the ``trackshift`` command does not pay for it:

- :func:`load_policy`: a trained policy from a run directory or a snapshot file
  (:class:`Policy`, :class:`PolicyLoadError`; ``trackshift.policy``).
- ``trackshift.sb3``: the Q-network's feature extractor for Stable-Baselines3 (needs it installed).
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

from services.simulator import ENV_ID, register_envs

if TYPE_CHECKING:
    from trackshift.policy import Policy, PolicyLoadError, load_policy

__all__ = ["ENV_ID", "Policy", "PolicyLoadError", "load_policy"]

register_envs()

_LAZY = {"Policy", "PolicyLoadError", "load_policy"}


def __getattr__(name: str) -> Any:
    if name in _LAZY:
        return getattr(importlib.import_module("trackshift.policy"), name)
    raise AttributeError(f"module 'trackshift' has no attribute {name!r}")
