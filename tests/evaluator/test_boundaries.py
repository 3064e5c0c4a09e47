"""``results.json``'s ``boundaries``: delays of the found shifts, misses and false alarms."""

from __future__ import annotations

import pytest

from services.evaluator.boundaries import boundary_scores


def test_found_missed_and_false_alarms():
    # shifts at 101, 201, 301 in a 400-step schedule
    got = boundary_scores("detected", "page-hinkley", [101, 201, 301], [50, 130, 150, 380], 400)
    assert got["shifts"] == [
        {"step": 101, "delay": 29, "missed": False},
        {"step": 201, "delay": None, "missed": True},
        {"step": 301, "delay": 79, "missed": False},
    ]
    assert got["found"] == 2
    assert got["false_alarms"] == 2  # 50 (before any shift) and 150 (a second hit of 101's)
    assert got["false_alarms_per_100k"] == pytest.approx(2 * 100_000 / 400)
    assert (got["mode"], got["detector"]) == ("detected", "page-hinkley")
    assert got["true_steps"] == [101, 201, 301] and got["detected_steps"] == [50, 130, 150, 380]


def test_a_detection_on_the_shifts_own_step_has_delay_zero_and_the_last_runs_to_the_end():
    got = boundary_scores("detected", "ks-image", [11], [11], 20)
    assert got["shifts"] == [{"step": 11, "delay": 0, "missed": False}]
    assert boundary_scores("detected", "ks-image", [11], [20], 20)["found"] == 1


def test_nothing_detected_misses_every_shift():
    got = boundary_scores("none", None, [5, 9], [], 12)
    assert [s["missed"] for s in got["shifts"]] == [True, True]
    assert got["false_alarms"] == 0 and got["false_alarms_per_100k"] == 0.0
    assert boundary_scores("detected", "wasserstein", [], [3], 10)["false_alarms"] == 1


@pytest.mark.parametrize(
    ("true", "detected", "total", "match"),
    [([5, 5], [], 10, "true_steps"), ([5], [7, 6], 10, "detected_steps"), ([5], [], 0, "total")],
)
def test_bad_input_is_refused(true, detected, total, match):
    with pytest.raises(ValueError, match=match):
        boundary_scores("detected", "page-hinkley", true, detected, total)


# -- in the evaluator's core: results.json's ``boundaries`` from the learner's stats ----------
def _run(
    tmp_path, learner: dict, detections: list[list[int] | None], revisits: list | None = None
) -> dict:
    import json
    from pathlib import Path

    from protocol.messages import LearnerStats
    from services.evaluator.settings import resolve
    from tests.evaluator.fakes import Rig, announce
    from tests.evaluator.test_core import SEED, train
    from tests.streams import frame_stream

    doc = {
        "experiment": {"run_id": "core", "preset": "qtable", "seed": SEED, "eval_steps": 20,
                       "schedule": "here"},
        "schedules": {"here": {"subtasks": [{"track": "straight", "steps": 30},
                                            {"track": "zero", "steps": 30}]}},
        "evaluator": {"record": False, "curve_steps": 0},
        "learner": learner,
    }  # fmt: skip
    rig = Rig(resolve(doc), tmp_path, frame_time=0.01)
    core = rig.core
    core.start()
    rig.serve(announce(0, 0, -1, "initial"))
    for i, d in enumerate(detections):
        core.on_stats(LearnerStats(step=40, subtask=1, episode=1, epsilon=0.5, loss=None,
                                   steps_per_s=1.0, updates=40, recent_returns=[], rejected={},
                                   detections=d,
                                   revisits=None if revisits is None else revisits[i]))  # fmt: skip
    train(rig, frame_stream(SEED, (30, 30)), {30: [announce(1, 30, 0, "subtask_end")],
                                              60: [announce(2, 60, 1, "subtask_end")]})  # fmt: skip
    rig.run_evaluations()
    path = core.finish()
    core.close()
    return dict(json.loads(Path(path).read_text()))


def test_results_score_the_detections_the_learners_stats_reported(tmp_path):
    learner = {"boundaries": "detected", "detector": "ks-image"}
    results = _run(tmp_path, learner, [[12], None, [12, 40]])  # None: an older learner's stats
    b = results["boundaries"]
    assert (b["mode"], b["detector"]) == ("detected", "ks-image")
    assert b["true_steps"] == [31] and b["detected_steps"] == [12, 40]
    assert b["shifts"] == [{"step": 31, "delay": 9, "missed": False}]
    assert b["false_alarms"] == 1 and b["false_alarms_per_100k"] == pytest.approx(1e5 / 60)


def test_announced_runs_have_no_boundaries_and_none_misses_every_shift(tmp_path):
    assert "boundaries" not in _run(tmp_path / "a", {}, [[]])
    b = _run(tmp_path / "n", {"boundaries": "none"}, [[]])["boundaries"]
    assert (b["mode"], b["detector"], b["found"]) == ("none", None, 0)


def test_results_keep_the_returns_a_recognising_learner_reported(tmp_path):
    learner = {"boundaries": "detected", "detector": "wasserstein", "recognise": True}
    results = _run(tmp_path, learner, [[12], [12, 40]], [[], [[52, 2, 0]]])
    assert results["boundaries"]["revisits"] == [[52, 2, 0]]
    assert "revisits" not in _run(tmp_path / "b", {"boundaries": "detected"}, [[12]])["boundaries"]


def test_boundary_scores_keep_revisits_only_when_given():
    assert "revisits" not in boundary_scores("detected", "wasserstein", [10], [12], 20)
    b = boundary_scores("detected", "wasserstein", [10], [12], 20, [(15, 1, 0)])
    assert b["revisits"] == [[15, 1, 0]]
