"""A whole in-process run with ``[learner] boundaries = "detected"``: the learner's detections
reach the evaluator through its stats and results.json scores them against the true shifts,
while the evaluated policies are still those of the true sub-task ends."""

from __future__ import annotations

import itertools
import json
import logging
from pathlib import Path
from typing import Any

import pytest

from services.common.config_file import check_document
from trackshift.experiment import resolve_experiment
from trackshift.run.inproc import InProcessRun

STEPS = (40, 40)


@pytest.mark.timeout(300)
def test_a_detecting_run_scores_its_detections_in_results_json(tmp_path: Path) -> None:
    doc: dict[str, Any] = {
        "experiment": {"run_id": "detect", "preset": "qtable", "seed": 4, "eval_steps": 5,
                       "schedule": "here"},
        "schedules": {"here": {"subtasks": [{"track": "straight", "steps": n} for n in STEPS]}},
        "evaluator": {"record": False, "curve_steps": 0, "matrix": False},
        "learner": {"boundaries": "detected", "detector": "page-hinkley", "ph_block": 2,
                    "ph_warmup": 4, "ph_threshold": 0.5, "ph_direction": "both"},
    }  # fmt: skip
    exp = resolve_experiment(check_document(doc))
    # 0.3 s a reading: the learner's stats (every 0.5 s) go out between every other message,
    # so the last detections reach the evaluator before it writes results.json
    ticks = itertools.count()
    run = InProcessRun(exp, tmp_path, 1000, logging.getLogger("test.detect"),
                       clock=lambda: 0.3 * next(ticks))  # fmt: skip
    path = run.run()
    learner = run.learner
    assert learner.detections, "the scripted settings fire on any stream"
    results = json.loads(Path(path).read_text())
    b = results["boundaries"]
    assert (b["mode"], b["detector"]) == ("detected", "page-hinkley")
    assert b["true_steps"] == [STEPS[0] + 1]
    assert b["detected_steps"] == learner.detections
    assert b["found"] + b["false_alarms"] == len(learner.detections)
    # the evaluated policies are the true ends' snapshots
    ends = [a for a in learner.announcements.values() if a.reason == "subtask_end"]
    assert [(a.step, a.subtask) for a in ends] == [(STEPS[0], 0), (sum(STEPS), 1)]
    stats = json.loads((tmp_path / "stats" / "learner.json").read_text())
    assert stats["boundaries"]["detected_steps"] == learner.detections
