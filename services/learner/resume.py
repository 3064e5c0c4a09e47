"""Checks shared by the agents' ``load_state_dict``."""

from __future__ import annotations

from typing import Any

from services.learner.config import checkpoint_config

OPERATIONAL_FIELDS = frozenset({"snapshot_period", "checkpoint_period", "torch_threads"})
"""Config fields that do not change what is learned: a resume may change them."""


def check_resume(kind: str, config: dict[str, Any], state: dict[str, Any]) -> None:
    """Refuse a checkpoint of another agent kind or made with other learning settings. A field
    added after the checkpoint was written counts as the value older code behaved as
    (:data:`services.learner.config.LATER_FIELDS`).

    :raises ValueError: naming the kind or the differing config fields.
    """
    if state.get("kind") != kind:
        raise ValueError(f"kind: checkpoint is {state.get('kind')!r}, agent is {kind!r}")
    theirs = checkpoint_config(state)
    if not isinstance(theirs, dict):
        raise ValueError("config: checkpoint has no config mapping")
    diff = sorted(k for k in config if k not in OPERATIONAL_FIELDS and theirs.get(k) != config[k])
    if diff:
        raise ValueError(f"config: checkpoint was made with other values for {', '.join(diff)}")
