"""A mixed sub-task through the whole system: config, sub-task events, training and matrix."""

from __future__ import annotations

import json

import pytest

from tests.integration.conftest import load_results, run_cli

pytestmark = [pytest.mark.slow, pytest.mark.timeout(400)]

MIX = {"mix": [{}, {"scene": "inverted"}, {"crossed_wheels": True}], "mix_period": 20}


def test_a_mixed_subtask_runs_in_process_and_is_evaluated_as_its_mix(tmp_path) -> None:
    cfg = tmp_path / "exp.toml"
    cfg.write_text(
        """
[experiment]
schedule = "mixed"
preset = "qtable"

[evaluator]
record = false

[schedules.mixed]
subtasks = [
  { track = "zero", steps = 200 },
  { track = "zero", steps = 200, overrides = { mix = [{}, { scene = "inverted" },
    { crossed_wheels = true }], mix_period = 20 } },
]
"""
    )
    run_dir = tmp_path / "run"
    # 60 evaluation steps: 20 on each entry of the mixed column.
    proc = run_cli("up", "--transport", "inproc", "--config", str(cfg), "--eval-steps", "60",
                   "--out", str(run_dir), "--quiet")  # fmt: skip
    assert proc.returncode == 0, proc.stderr[-3000:]
    resolved = json.loads((run_dir / "config.json").read_text())
    assert resolved["experiment"]["schedule"]["subtasks"][1]["overrides"] == MIX
    results = load_results(run_dir)
    assert [s["overrides"] for s in results["subtasks"]] == [{}, MIX]
    assert [s["overrides"] for s in results["settings"]] == [{}, MIX]
    history = results["subtasks"][1]["history"]
    # Episodes cut short (not lost lines): at each of the nine switches and the phase's end.
    assert history["steps"] == 200 and history["episodes"] - history["line_losses"] >= 10
    assert all(None not in row for row in results["matrix"]["reward_per_step"])
