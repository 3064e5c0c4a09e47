"""The learner's part of the experiment file: a preset, overrides on it, the seed.

Pure logic; ``trackshift up`` calls :func:`resolve` before any process starts so that an unknown
preset or a bad hyper-parameter is refused with the field named.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from services.common.config_file import ConfigError, section, seed_of, train_envs
from services.common.schedule_facts import schedule_facts
from services.learner.config import LearnerConfig
from services.learner.presets import get_preset


@dataclass(frozen=True)
class LearnerSettings:
    """What the learner service needs."""

    preset: str
    """The preset's name (recorded in results)."""
    config: LearnerConfig
    """The preset with the ``[learner]`` overrides applied, validated."""
    seed: int
    """Seed of the agent's generators (exploration, initial weights, replay sampling)."""
    train_envs: int = 1
    """Training envs acted in at once (``[experiment].train_envs``): batched inference, one
    update per environment step (:mod:`services.learner.core`)."""
    total_steps: int | None = None
    """Steps learned from over the whole schedule (every env's); a ``RunDone`` before them is
    refused. None: not known, any ``RunDone`` ends the run."""


def resolve(doc: dict[str, Any]) -> LearnerSettings:
    """Resolve the learner settings from an experiment document.

    :raises ConfigError: unknown preset, unknown or invalid field (named).
    """
    exp = section(doc, "experiment")
    name = exp.get("preset", "qtable")
    seed = seed_of(doc)
    if not isinstance(name, str):
        raise ConfigError(f"[experiment].preset: must be a preset name, got {name!r}")
    try:
        config = get_preset(name, section(doc, "learner"))
        config.validate()
    except ConfigError as exc:
        if exc.field is None:
            raise
        # the config knows its fields by name; the operator needs them placed in the file
        where = "[experiment].preset" if exc.field == "preset" else f"[learner].{exc.field}"
        raise ConfigError(f"{where}: {str(exc).removeprefix(f'{exc.field}: ')}") from exc
    except (ValueError, TypeError, KeyError) as exc:
        raise ConfigError(f"[learner]: {exc}") from exc
    total = schedule_facts(doc).total_steps
    return LearnerSettings(str(name), config, seed, train_envs(doc), total)
