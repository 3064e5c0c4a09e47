"""The evaluator's part of the experiment file."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from services.common.config_file import (
    EVALUATOR_KEYS,
    MAX_STEPS,
    ConfigError,
    check_keys,
    integer,
    section,
    seed_of,
    train_envs,
)
from services.common.schedule_facts import ScheduleFacts, schedule_facts


@dataclass(frozen=True)
class EvaluatorSettings:
    """What the evaluator service needs."""

    preset: str
    """The learner preset's name, recorded in results.json."""
    seed: int
    """Experiment seed: seeds the evaluation envs and the greedy tie-breaks."""
    eval_steps: int
    """Evaluation steps (actions) per frozen policy: the paper's 5,000."""
    matrix: bool = True
    """Evaluate the untrained and every frozen policy on every sub-task's setting (the task x
    policy matrix behind forgetting and transfer); False: only each sub-task's own policy."""
    curve_steps: int = 1000
    """Steps of each learning-curve evaluation (of the learner's periodic snapshots, taken every
    ``[learner].snapshot_period`` steps); 0 = none."""
    record: bool = True
    """Write the Rerun recording (``recordings/*.rrd`` in the run directory)."""
    train_envs: int = 1
    """Training envs the learner acts in (``[experiment].train_envs``). The history metrics and
    episodes come from the first (``train``); the others run the same schedule in step with it
    and count in the timing's ``env_steps_per_s``."""
    schedule: ScheduleFacts | None = None
    """The training schedule, resolved as the simulator resolves it: sub-task events, policy
    announcements and snapshots that contradict it are refused. None: not known, believed."""


def resolve(doc: dict[str, Any]) -> EvaluatorSettings:
    """Resolve the evaluator settings from an experiment document.

    :raises ConfigError: with the field named.
    """
    exp = section(doc, "experiment")
    seed = seed_of(doc)
    steps = integer(exp.get("eval_steps", 5000), "[experiment].eval_steps", 1, MAX_STEPS)
    preset = exp.get("preset", "qtable")
    if not isinstance(preset, str):
        raise ConfigError(f"[experiment].preset: must be a string, got {preset!r}")
    ev = section(doc, "evaluator")
    check_keys(ev, "[evaluator]", EVALUATOR_KEYS)
    record = ev.get("record", True)
    if not isinstance(record, bool):
        raise ConfigError(f"[evaluator].record: must be true or false, got {record!r}")
    matrix = ev.get("matrix", True)
    if not isinstance(matrix, bool):
        raise ConfigError(f"[evaluator].matrix: must be true or false, got {matrix!r}")
    curve = integer(ev.get("curve_steps", 1000), "[evaluator].curve_steps", 0, MAX_STEPS)
    return EvaluatorSettings(
        preset, seed, steps, matrix, curve, record, train_envs(doc), schedule_facts(doc)
    )
