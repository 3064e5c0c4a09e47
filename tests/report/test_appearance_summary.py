"""experiments/appearance/summarize.py: per-seed forgetting and line losses from results.json."""

from __future__ import annotations

import importlib.util
from pathlib import Path
from types import ModuleType

import pytest

from services.evaluator.transfer import transfer_metrics
from tests.report.fakes import results_doc, write_run

SCRIPT = Path(__file__).resolve().parents[2] / "experiments" / "appearance" / "summarize.py"
MATRIX = [
    [0.0, 0.1, -0.2],
    [0.4, 0.2, 0.0],
    [0.5, 0.45, 0.1],
    [0.1, 0.35, 0.4],
]
# rows: untrained, after S1, after S2, after S3; distinct counts so a wrong cell shows
LOSSES = [[9, 9, 9], [1, 7, 9], [2, 3, 9], [40, 50, 0]]


def _script() -> ModuleType:
    spec = importlib.util.spec_from_file_location("appearance_summarize", SCRIPT)
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def _run(root: Path, preset: str, seed: int) -> None:
    doc = results_doc(preset, seed, [1, 2, 3], [1, 2, 3], schema=2, matrix=MATRIX)
    doc["matrix"]["line_losses"] = LOSSES
    doc["transfer"] = transfer_metrics(MATRIX)
    write_run(root / preset / f"seed{seed}", doc)


def test_rows_per_seed_in_preset_order(tmp_path: Path) -> None:
    for preset, seed in [("mine", 1), ("dqn-agem", 2), ("dqn-er", 2), ("dqn-er", 1)]:
        _run(tmp_path, preset, seed)
    table = _script().collect(tmp_path)
    assert list(table) == ["dqn-er", "dqn-agem", "mine"]  # the comparison's order, then the rest
    assert [r["seed"] for r in table["dqn-er"]] == [1, 2]
    row = table["dqn-er"][0]
    # forgetting of S1: after S1 0.4, final 0.1; of S2: after S2 0.45, final 0.35
    assert row["forgetting"] == pytest.approx([0.3, 0.1])
    assert row["mean_forgetting"] == pytest.approx(0.2)
    # from the best earlier policy: S1 best 0.5 (after S2), final 0.1
    assert row["forgetting_from_best"] == pytest.approx([0.4, 0.1])
    assert row["line_losses_fresh"] == [1, 3]
    assert row["line_losses_final"] == [40, 50]


def test_markdown_and_errors(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    script = _script()
    with pytest.raises(SystemExit):
        script.main([str(tmp_path)])  # no runs: a usage error, not an empty table
    assert "no <preset>/seed*/results.json" in capsys.readouterr().err
    _run(tmp_path, "dqn-er", 1)
    assert script.main([str(tmp_path)]) == 0
    out = capsys.readouterr().out
    assert "| dqn-er | 1 | 0.200 | 0.300 | 0.100 | 0.400 | 1 -> 40 | 3 -> 50 |" in out
