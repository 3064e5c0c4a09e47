"""Resolving a whole experiment before any process starts.

An experiment is one document (``services.common.config_file``); each service resolves its own
part. This module asks all three, so a broken file or option is refused with the field named
before anything runs, and writes the fully resolved document that the services then read.
"""

from __future__ import annotations

import secrets
from dataclasses import dataclass
from typing import Any

from protocol.keys import is_valid_id
from services.common.config_file import ConfigError, check_document, merge, section, seed_of
from services.evaluator.settings import EvaluatorSettings
from services.evaluator.settings import resolve as resolve_evaluator
from services.learner.settings import LearnerSettings
from services.learner.settings import resolve as resolve_learner
from services.simulator.settings import SimSettings
from services.simulator.settings import resolve as resolve_sim
from services.simulator.settings import to_data as sim_to_data


@dataclass(frozen=True)
class Experiment:
    """An experiment resolved for every service."""

    run_id: str
    sim: SimSettings
    learner: LearnerSettings
    evaluator: EvaluatorSettings
    document: dict[str, Any]
    """The resolved document: what ``config.json`` in the run directory holds."""


def new_run_id(preset: str, seed: int) -> str:
    """A run id that names what ran and cannot collide with another run on the network."""
    base = "".join(c if c.isalnum() or c in "-_" else "-" for c in preset)[:40]
    return f"{base}-s{seed}-{secrets.token_hex(4)}"


def resolve_experiment(doc: dict[str, Any]) -> Experiment:
    """Resolve and validate every part of ``doc``.

    :raises ConfigError: the first problem found, with its field.
    """
    check_document(doc)  # a stored config.json comes here without load_document
    exp = section(doc, "experiment")
    # The seed goes into a new run id: a bad one must be reported as itself.
    seed = seed_of(doc)
    run_id = exp.get("run_id") or new_run_id(str(exp.get("preset", "qtable")), seed)
    if not is_valid_id(run_id):
        raise ConfigError(f"[experiment].run_id: letters, digits, '-' and '_' only, got {run_id!r}")
    doc = merge(doc, {"experiment": {"run_id": run_id}})
    sim = resolve_sim(doc)
    learner = resolve_learner(doc)
    evaluator = resolve_evaluator(doc)
    sim_data = sim_to_data(sim)
    resolved_exp = {
        **{k: v for k, v in exp.items() if k != "train_steps"},
        "run_id": run_id,
        "preset": learner.preset,
        "seed": sim.seed,
        "eval_steps": evaluator.eval_steps,
        "world": sim_data["world"],
        "schedule": sim_data["schedule"],
        "realtime": sim.realtime,
        "resend_after": sim.resend_after,
        "checkpoint_every": sim.checkpoint_every,
    }
    document = {
        "experiment": resolved_exp,
        "world": section(doc, "world"),
        "learner": learner.config.to_dict(),
        "evaluator": {
            "matrix": evaluator.matrix,
            "curve_steps": evaluator.curve_steps,
            "record": evaluator.record,
            "eval_blocks": evaluator.eval_blocks,
            "eval_start_offset": evaluator.eval_start_offset,
            "eval_start_heading_deg": evaluator.eval_start_heading_deg,
            "curve_window": evaluator.curve_window,
            "tensorboard": evaluator.tensorboard,
        },
    }
    return Experiment(run_id, sim, learner, evaluator, document)
