"""The report reads every results schema the evaluator has written: /1, /2 and /3 (the
committed results are /2), and refuses a /3 document whose new fields are malformed."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import pytest

from tests.report.fakes import results_doc, write_run
from trackshift.report.make import make_report
from trackshift.report.runs import RunError, check_results, load_runs

ROOT = Path(__file__).resolve().parents[2]
MATRIX = [[0.0, 0.1, -0.2], [0.4, 0.2, 0.0], [0.5, 0.45, 0.1], [0.1, 0.35, 0.4]]


def test_runs_of_schemas_2_and_3_are_one_group(tmp_path: Path) -> None:
    root = tmp_path / "runs"
    write_run(root / "two", results_doc("dqn-er", 1, [3, 2, 1], [4, 3, 2], schema=2, matrix=MATRIX))
    write_run(root / "three", results_doc("dqn-er", 2, [3, 2, 1], [4, 3, 2], schema=3,
                                          matrix=MATRIX))  # fmt: skip
    runs, skipped = load_runs([root])
    assert skipped == [] and sorted(r.schema_version for r in runs) == [2, 3]
    make_report([root], tmp_path / "report", figures=False)
    md = (tmp_path / "report" / "tables.md").read_text()
    assert "| dqn-er | 2 |" in md  # both runs averaged in one row


def test_the_committed_results_still_load() -> None:
    runs, skipped = load_runs([ROOT / "results"])
    assert 2 in {r.schema_version for r in runs}
    assert not [s for s in skipped if "schema" in s.reason]


@pytest.mark.parametrize(
    ("change", "says"),
    [
        ({"setting_of_column": [0, 2, 1]}, "setting_of_column"),
        ({"setting_of_column": [0, 0]}, "setting_of_column"),
        ({"matrix_se": [[None] * 3] * 3}, "matrix_se must have 4 rows"),
        ({"matrix_blocks": [[None] * 2] * 4}, r"matrix_blocks\[0\] must have 3 columns"),
        ({"train_curve": None}, "train_curve must have 3"),
        ({"train_curve": [[[1, 0.1]], [], []]}, r"train_curve\[0\]"),
    ],
)
def test_a_malformed_version_3_field_is_named(change: dict[str, Any], says: str) -> None:
    doc = results_doc("dqn-er", 1, [3, 2, 1], [4, 3, 2], schema=3, matrix=MATRIX)
    assert check_results(doc) == 3
    doc.update(change)
    with pytest.raises(RunError, match=says):
        check_results(doc)


@pytest.mark.parametrize(
    ("learner", "evaluator", "says"),
    [
        ({"snapshot_period": 0}, {"curve_steps": 1000},
         "periodic snapshots were off ([learner].snapshot_period = 0)"),
        ({"snapshot_period": 10_000}, {"curve_steps": 0},
         "periodic evaluation was off ([evaluator].curve_steps = 0)"),
        ({"snapshot_period": 10_000}, {"curve_steps": 1000},
         "its 3,000 training steps are fewer than [learner].snapshot_period (10,000)"),
    ],
)  # fmt: skip
def test_a_run_without_a_learning_curve_is_told_why_not_its_schema(
    tmp_path: Path, learner: dict[str, Any], evaluator: dict[str, Any], says: str
) -> None:
    doc = results_doc("dqn-er", 1, [3, 2, 1], [4, 3, 2], schema=3, matrix=MATRIX)
    doc["learning_curve"] = []
    run_dir = write_run(tmp_path / "run", doc)
    config = json.loads((run_dir / "config.json").read_text())
    (run_dir / "config.json").write_text(json.dumps({**config, "learner": learner,
                                                     "evaluator": evaluator}))  # fmt: skip
    (run,), _ = load_runs([run_dir])
    assert run.notes == [f"no learning curve: {says}"]


def test_the_learning_curve_figure_says_why_no_run_has_one(tmp_path: Path) -> None:
    from trackshift.report.figures import draw_learning_curve
    from trackshift.report.tables import group_runs

    runs = []
    for seed, schema in ((1, 1), (2, 3)):
        doc = results_doc("dqn-er", seed, [3, 2, 1], [4, 3, 2], schema=schema, matrix=MATRIX)
        doc["learning_curve"] = []
        run_dir = write_run(tmp_path / f"seed{seed}", doc)
        config = json.loads((run_dir / "config.json").read_text())
        config["learner"] = {"snapshot_period": 0}
        (run_dir / "config.json").write_text(json.dumps(config))
        runs += load_runs([run_dir])[0]
    (group,) = group_runs(runs)
    said = draw_learning_curve(group)
    assert isinstance(said, str)
    assert said.endswith(
        "no run holds a learning curve: periodic snapshots were off "
        "([learner].snapshot_period = 0); schema /1 has none"
    )


BOUNDARIES = {
    "mode": "detected",
    "detector": "wasserstein",
    "true_steps": [4001, 8001],
    "detected_steps": [4400, 9000, 9500],
    "shifts": [{"step": 4001, "delay": 399, "missed": False},
               {"step": 8001, "delay": 999, "missed": False}],
    "found": 2,
    "false_alarms": 1,
    "false_alarms_per_100k": 8.3,
}  # fmt: skip


def test_the_report_tables_a_runs_detected_boundaries(tmp_path: Path) -> None:
    doc = results_doc("dqn-er", 1, [3, 2, 1], [4, 3, 2], schema=3, matrix=MATRIX)
    missed = [{"step": 4001, "delay": 399, "missed": False},
              {"step": 8001, "delay": None, "missed": True}]  # fmt: skip
    doc["boundaries"] = {**BOUNDARIES, "shifts": missed}
    run_dir = write_run(tmp_path / "run", doc)
    make_report([run_dir], tmp_path / "report")
    md = (tmp_path / "report" / "tables.md").read_text()
    assert "## Task boundaries" in md
    assert "| dqn-er | 1 | detected | wasserstein | 1/2 | 399, missed | 8.3 |" in md


def test_the_report_tables_the_returns_a_learner_recognised(tmp_path: Path) -> None:
    doc = results_doc("dqn-er", 1, [3, 2, 1], [4, 3, 2], schema=3, matrix=MATRIX)
    doc["boundaries"] = {**BOUNDARIES, "revisits": [[9200, 2, 0]]}
    other = results_doc("dqn-er", 2, [3, 2, 1], [4, 3, 2], schema=3, matrix=MATRIX)
    other["boundaries"] = BOUNDARIES  # from a learner that did not recognise
    runs = [write_run(tmp_path / "a", doc), write_run(tmp_path / "b", other)]
    make_report(runs, tmp_path / "report")
    md = (tmp_path / "report" / "tables.md").read_text()
    assert "| false alarms / 100k steps | returns recognised (task = earlier task) |" in md
    assert "| dqn-er | 1 | detected | wasserstein | 2/2 | 399, 999 | 8.3 | 2 = 0 |" in md
    assert "| dqn-er | 2 | detected | wasserstein | 2/2 | 399, 999 | 8.3 | – |" in md


def test_an_announced_run_has_no_boundaries_table(tmp_path: Path) -> None:
    doc = results_doc("dqn-er", 1, [3, 2, 1], [4, 3, 2], schema=3, matrix=MATRIX)
    make_report([write_run(tmp_path / "run", doc)], tmp_path / "report")
    assert "Task boundaries" not in (tmp_path / "report" / "tables.md").read_text()


@pytest.mark.parametrize(
    ("change", "says"),
    [
        ({"mode": "announced"}, "boundaries.mode"),
        ({"shifts": [{"delay": -3}]}, r"boundaries.shifts\[0\].delay"),
        ({"shifts": "many"}, "boundaries.shifts"),
        ({"false_alarms_per_100k": float("nan")}, "false_alarms_per_100k"),
        ({"false_alarms_per_100k": "8"}, "false_alarms_per_100k"),
        ({"detector": 3}, "boundaries.detector"),
        ({"revisits": [[9200, 2, 2]]}, r"boundaries.revisits\[0\]"),
        ({"revisits": "some"}, "boundaries.revisits"),
    ],
)
def test_a_malformed_boundaries_object_is_a_note_not_a_crash(
    tmp_path: Path, change: dict[str, Any], says: str
) -> None:
    import re

    doc = results_doc("dqn-er", 1, [3, 2, 1], [4, 3, 2], schema=3, matrix=MATRIX)
    doc["boundaries"] = {**BOUNDARIES, **change}
    (run,), skipped = load_runs([write_run(tmp_path / "run", doc)])
    assert not skipped and run.boundaries is None
    assert any(re.search(says, n) and "boundaries table" in n for n in run.notes), run.notes
