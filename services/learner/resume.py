"""Checks shared by the agents' ``load_state_dict``."""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

OPERATIONAL_FIELDS = frozenset({"snapshot_period", "checkpoint_period", "torch_threads"})
"""Config fields that do not change what is learned: a resume may change them."""
OTHER_BUILD = "rerun with --fresh"
"""What to do about a checkpoint whose config another build wrote."""


def check_resume(kind: str, config: dict[str, Any], state: dict[str, Any]) -> None:
    """Refuse a checkpoint of another agent kind, made with other learning settings, or written
    by another build: a config lacking one of this build's fields (or holding one it does not
    know) does not say what was learned with, so no value is assumed for it.

    :param kind: this agent's kind.
    :param config: this agent's config (``LearnerConfig.to_dict()``).
    :param state: the checkpoint's agent state.
    :raises ValueError: naming the kind, or the differing, missing or unknown config fields.
    """
    if state.get("kind") != kind:
        raise ValueError(f"kind: checkpoint is {state.get('kind')!r}, agent is {kind!r}")
    theirs = state.get("config")
    if not isinstance(theirs, Mapping):
        raise ValueError("config: checkpoint has no config mapping")
    # Differing values first: another method's checkpoint lacks this method's settings too, and
    # the method is what the operator must hear about.
    diff = sorted(
        k for k in config if k not in OPERATIONAL_FIELDS and k in theirs and theirs[k] != config[k]
    )
    if diff:
        raise ValueError(f"config: checkpoint was made with other values for {', '.join(diff)}")
    missing = sorted(k for k in config if k not in theirs)
    if missing:
        raise ValueError(
            f"config: checkpoint has no {', '.join(missing)} (written by an older build, before "
            f"the field existed); {OTHER_BUILD}"
        )
    unknown = sorted(str(k) for k in theirs if k not in config)
    if unknown:
        raise ValueError(
            f"config: checkpoint has fields this build does not know, {', '.join(unknown)} "
            f"(written by another build); {OTHER_BUILD}"
        )
