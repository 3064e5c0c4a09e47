"""Small finished runs and snapshot files for the policy API's tests."""

from __future__ import annotations

import logging
from pathlib import Path

import numpy as np
import torch

from protocol.codec import encode
from protocol.messages import PolicySnapshot
from services.common.config_file import check_document
from services.policy.network import QNetwork
from services.policy.snapshot import SNAPSHOT_FORMAT, pack_weights
from trackshift.experiment import resolve_experiment
from trackshift.run.inproc import InProcessRun

TRAIN_STEPS = 200
"""Training steps of the tiny run (one sub-task on the zero track: a Q-table learns in ~2 s)."""


def make_tiny_run(run_dir: Path) -> Path:
    """A finished one-sub-task Q-table run in ``run_dir`` (snapshots v0 and v1), made in process.

    :param run_dir: the run directory to write.
    """
    doc = {
        "experiment": {"run_id": "tiny", "preset": "qtable", "seed": 1, "eval_steps": 5,
                       "schedule": "one"},
        "schedules": {"one": {"subtasks": [{"track": "zero", "steps": TRAIN_STEPS}]}},
        "evaluator": {"record": False, "curve_steps": 0, "matrix": False},
    }  # fmt: skip
    exp = resolve_experiment(check_document(doc))
    InProcessRun(exp, run_dir, 1000, logging.getLogger("test.tiny_run")).run()
    return run_dir


def write_dqn_snapshot(path: Path, version: int = 0, seed: int = 0) -> PolicySnapshot:
    """A DQN snapshot of a randomly initialised network, written to ``path`` as the learner does.

    :param path: the ``.snap`` file.
    :param version: the policy version it holds.
    :param seed: torch seed of the network's initial weights.
    """
    torch.manual_seed(seed)
    arrays = {k: v.detach().numpy() for k, v in QNetwork(frames=3).state_dict().items()}
    snap = PolicySnapshot(
        version=version,
        kind="dqn",
        step=0,
        subtask=-1,
        reason="initial",
        metadata={"format": SNAPSHOT_FORMAT, "frame_stack": 3},
        weights=pack_weights({k: np.asarray(v) for k, v in arrays.items()}),
    )
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_bytes(encode(snap))
    return snap
