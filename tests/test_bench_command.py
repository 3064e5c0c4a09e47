"""`trackshift bench` reports failed pieces and exits 1 for them, never for a missed target."""

from __future__ import annotations

from typing import Any

import pytest

from trackshift.tools import bench


def _doc(**pieces: Any) -> dict[str, Any]:
    return {"bench": "trackshift", "machine": {"nproc": 2}, "budgets": {}, **pieces}


def test_failed_pieces_lists_crashed_pieces_and_end_to_end_errors():
    doc = _doc(
        simulator={"default": {}},
        zenoh_rtt={"error": "zenoh_rtt.py exited 1"},
        end_to_end={"presets": {}, "errors": [{"error": "end_to_end.py timed out"}]},
    )
    assert bench.failed_pieces(doc) == ["zenoh_rtt", "end_to_end"]
    assert bench.failed_pieces(_doc(simulator={}, end_to_end={"presets": {}})) == []


@pytest.mark.parametrize(("pieces", "code"), [({"sb3": {"error": "x"}}, 1), ({"sb3": {}}, 0)])
def test_exit_status_follows_failed_pieces(monkeypatch, capsys, pieces, code):
    def fake_run_all(b: bench.Budgets, presets: Any) -> dict[str, Any]:
        doc = _doc(**pieces)
        doc["targets"] = [bench._row("a target", 1.0, False, "cmd")]  # a miss is not a failure
        return doc

    monkeypatch.setattr(bench, "run_all", fake_run_all)
    assert bench.main(["--quick"]) == code
    err = capsys.readouterr().err
    assert ("pieces failed: sb3" in err) == (code == 1)


def test_the_scaling_target_is_the_ratio_of_n_4_to_n_1_and_a_failed_run_is_a_failed_piece():
    runs = [{"train_envs": 1, "steps_per_s": 100.0}, {"train_envs": 4, "steps_per_s": 150.0}]
    (row,) = [r for r in bench.targets(_doc(scaling={"runs": runs})) if "N = 4" in r["target"]]
    assert row["met"] is False and row["measured"].startswith("1.50x")
    runs[1]["steps_per_s"] = 210.0
    (row,) = [r for r in bench.targets(_doc(scaling={"runs": runs})) if "N = 4" in r["target"]]
    assert row["met"] is True
    (row,) = [r for r in bench.targets(_doc()) if "N = 4" in r["target"]]
    assert row["met"] is None  # not measured
    assert bench.failed_pieces(_doc(scaling={"runs": runs, "errors": [4]})) == ["scaling"]


def test_the_in_process_targets_read_the_in_process_piece_and_sb3():
    e2e = {
        "presets": {
            "qtable": {"in_process": {"steps_per_s": 9000.0}, "ratio": 0.5},
            "dqn-er": {"in_process": {"steps_per_s": 150.0}},
        }
    }
    rows = {r["target"]: r for r in bench.targets(_doc(end_to_end=e2e, sb3={"steps_per_s": 200.0}))}
    assert rows["qtable in process >= 8,000 steps/s"]["met"] is True
    assert rows["qtable end to end / in process >= 0.6"]["measured"] == 0.5
    sb3 = rows["dqn-er in process / SB3 DQN in process >= 1.0"]
    assert sb3["met"] is False and sb3["measured"].startswith("0.75")
