"""`trackshift bench` reports failed pieces and exits 1 for them, never for a missed target."""

from __future__ import annotations

from typing import Any

import pytest

from trackshift import bench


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
