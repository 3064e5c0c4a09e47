"""Learning curves and ``metrics.csv`` through the in-process runner: the learner's periodic
snapshots become the learning curve without changing what is learned, ``metrics.csv`` holds the
run's rows, and a resumed run writes none of them twice."""

from __future__ import annotations

import csv
import logging
from pathlib import Path
from typing import Any

import pytest

from protocol.messages import Command, Frame, Message
from services.common import statefile
from services.common.config_file import ConfigError, check_document
from services.evaluator.metrics_csv import COLUMNS, METRICS
from trackshift.experiment import Experiment, resolve_experiment
from trackshift.run.inproc import InProcessRun

STEPS = (30, 20)
"""Steps of the two sub-tasks (both on the straight: one floor to render)."""
TRACKS = ("straight", "straight")


def experiment(
    snapshot_period: int, *, matrix: bool = True, tensorboard: bool = False
) -> Experiment:
    """A two-sub-task Q-table run with periodic snapshots every ``snapshot_period`` steps."""
    doc: dict[str, Any] = {
        "experiment": {"run_id": "curves", "preset": "qtable", "seed": 4, "eval_steps": 8,
                       "schedule": "here"},
        "schedules": {"here": {"subtasks": [{"track": t, "steps": n}
                                            for t, n in zip(TRACKS, STEPS, strict=True)]}},
        "learner": {"snapshot_period": snapshot_period},
        "evaluator": {"record": False, "curve_steps": 6, "matrix": matrix, "curve_window": 7,
                      "tensorboard": tensorboard},
    }  # fmt: skip
    return resolve_experiment(check_document(doc))


def run(exp: Experiment, run_dir: Path | None, seen: list[Message] | None = None,
        checkpoint_every: int = 1000) -> InProcessRun:  # fmt: skip
    watch = None if seen is None else seen.append
    r = InProcessRun(exp, run_dir, checkpoint_every, logging.getLogger("test.curves"),
                     watch=watch)  # fmt: skip
    r.run()
    return r


def rows(run_dir: Path) -> list[dict[str, str]]:
    with (run_dir / METRICS).open(newline="") as f:
        reader = csv.DictReader(f)
        assert tuple(reader.fieldnames or ()) == COLUMNS
        return list(reader)


def test_periodic_snapshots_make_the_learning_curve_and_change_nothing_learned() -> None:
    off: list[Message] = []
    on: list[Message] = []
    a = run(experiment(0), None, off)
    b = run(experiment(10), None, on)
    assert a.evaluator is not None and b.evaluator is not None
    assert a.evaluator.curve == []
    curve = b.evaluator.curve
    # Every 10 steps over the whole schedule, each on the setting of the sub-task it was in.
    assert [(p["step"], p["subtask"]) for p in curve] == [(10, 0), (20, 0), (30, 0), (40, 1),
                                                          (50, 1)]  # fmt: skip
    assert all(p["steps"] == 6 for p in curve)
    reasons = [b.learner.announcements[v].reason for v in sorted(b.learner.announcements)]
    assert reasons.count("periodic") == 5 and reasons.count("subtask_end") == 2

    def train_actions(seen: list[Message]) -> list[int]:
        return [m.action for m in seen if isinstance(m, Command) and m.env == "train"]

    assert train_actions(on) == train_actions(off)
    assert b.evaluator.plan.done.keys() == a.evaluator.plan.done.keys()
    for key, cell in a.evaluator.plan.done.items():
        assert b.evaluator.plan.done[key].stats == cell.stats


def test_metrics_csv_holds_the_training_windows_episodes_and_evaluations(tmp_path: Path) -> None:
    r = run(experiment(10), tmp_path)
    assert r.evaluator is not None
    table = rows(tmp_path)
    kinds = {row["kind"] for row in table}
    assert {"train", "episode", "curve", "matrix"} <= kinds
    # Windows of 7 steps, the last of each sub-task cut by its end.
    train = [(int(x["step"]), int(x["subtask"])) for x in table if x["kind"] == "train"]
    assert train == [(7, 0), (14, 0), (21, 0), (28, 0), (30, 0), (37, 1), (44, 1), (50, 1)]
    curve = [x for x in table if x["kind"] == "curve"]
    assert [(int(x["step"]), int(x["policy_version"]), float(x["reward_per_step"]))
            for x in curve] == [(p["step"], p["policy_version"], p["reward_per_step"])
                                for p in r.evaluator.curve]  # fmt: skip
    matrix = [x for x in table if x["kind"] == "matrix"]
    # Three policies on one setting (both sub-tasks train on the same: one column).
    assert len(matrix) == len(r.evaluator.plan.done) == 3
    assert {(int(x["step"]), int(x["subtask"])) for x in matrix} == {(0, -1), (30, 0), (50, 1)}
    episodes = [float(x["episode_return"]) for x in table if x["kind"] == "episode"]
    assert episodes == [e.episode_return for e in r.evaluator.train_episodes.episodes]


class Stop(KeyboardInterrupt):
    """Raised by the watch to stop a run midway, as Ctrl-C does."""


def test_a_resumed_run_writes_no_row_twice(tmp_path: Path) -> None:
    exp = experiment(10, matrix=False)
    run(exp, tmp_path / "clean", checkpoint_every=10)

    stopped = tmp_path / "stopped"

    def stop_late(msg: Message) -> None:
        # Past the checkpoint at step 40 and the window that ends at 44.
        if isinstance(msg, Frame) and msg.env == "train" and msg.step == 45:
            raise Stop

    first = InProcessRun(exp, stopped, 10, logging.getLogger("test.curves"), watch=stop_late)
    with pytest.raises(Stop):
        first.run()
    # Rows were written after the evaluator's last state file: those are the ones to cut.
    kept = statefile.load(stopped / statefile.EVALUATOR_FILE, "evaluator")["metrics_bytes"]
    assert 0 < kept < (stopped / METRICS).stat().st_size
    run(exp, stopped, checkpoint_every=10)

    def steady(table: list[dict[str, str]]) -> list[tuple[str, ...]]:
        # The learner's rows follow the wall clock: their number differs from run to run; and
        # where an evaluation's row falls among the training rows depends on when it ran.
        return sorted(tuple(row.values()) for row in table if row["kind"] != "learner")

    assert steady(rows(stopped)) == steady(rows(tmp_path / "clean"))


def test_tensorboard_event_files_hold_the_same_curve(tmp_path: Path) -> None:
    pytest.importorskip("tensorboard")
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    exp = experiment(10, tensorboard=True)
    r = run(exp, tmp_path)
    assert r.evaluator is not None
    events = EventAccumulator(str(tmp_path / "tensorboard"))
    events.Reload()
    assert {"train/reward_per_step", "episode/episode_return", "curve/reward_per_step",
            "matrix/setting0-straight"} <= set(events.Tags()["scalars"])  # fmt: skip
    curve = [(e.step, e.value) for e in events.Scalars("curve/reward_per_step")]
    assert curve == [(p["step"], pytest.approx(p["reward_per_step"], abs=1e-6))
                     for p in r.evaluator.curve]  # fmt: skip


def test_tensorboard_without_its_package_is_refused_naming_the_field(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    import importlib.util

    real = importlib.util.find_spec

    def find_spec(name: str, *args: Any) -> Any:
        return None if name == "tensorboard" else real(name, *args)

    monkeypatch.setattr(importlib.util, "find_spec", find_spec)
    with pytest.raises(ConfigError, match=r"\[evaluator\]\.tensorboard: the tensorboard package"):
        experiment(10, tensorboard=True)
