"""Schedules with world overrides through the whole system: config, sub-task events, matrix."""

from __future__ import annotations

import json

import pytest

from tests.integration.conftest import load_results

pytestmark = [pytest.mark.slow, pytest.mark.timeout(400)]


def test_appearance_schedule_reaches_the_evaluator_as_settings(tiny_up, tmp_path) -> None:
    cfg = tmp_path / "exp.toml"
    cfg.write_text("[evaluator]\nrecord = false\n")
    proc, run_dir = tiny_up("--schedule", "appearance", "--preset", "qtable", "--config",
                            str(cfg), steps=300, evals=100)  # fmt: skip
    assert proc.returncode == 0, proc.stderr[-3000:]
    results = load_results(run_dir)
    scenes = [s["overrides"].get("scene") for s in results["settings"]]
    assert scenes == ["default", "blue_grey", "inverted"]
    settings_overrides = [s["overrides"] for s in results["settings"]]
    assert [s["overrides"] for s in results["subtasks"]] == settings_overrides
    # One matrix column per sub-task setting; every policy row evaluated on each of them.
    assert all(len(row) == 3 and None not in row for row in results["matrix"]["reward_per_step"])
    assert len(results["matrix"]["rows"]) == 4


def test_user_schedule_with_overrides_round_trips_through_the_config(tiny_up, tmp_path) -> None:
    cfg = tmp_path / "exp.toml"
    cfg.write_text(
        """
[experiment]
schedule = "mine"

[evaluator]
matrix = false
record = false

[schedules.mine]
subtasks = [
  { track = "straight", steps = 200 },
  { track = "zero", steps = 200, overrides = { crossed_wheels = true, motor_gains = [1.0, 0.5] } },
]
"""
    )
    run_dir = tmp_path / "run"
    from tests.integration.conftest import run_cli

    proc = run_cli("up", "--config", str(cfg), "--eval-steps", "50", "--out", str(run_dir),
                   "--quiet")  # fmt: skip
    assert proc.returncode == 0, proc.stderr[-3000:]
    resolved = json.loads((run_dir / "config.json").read_text())
    subtasks = resolved["experiment"]["schedule"]["subtasks"]
    assert subtasks[1] == {
        "track": "zero",
        "steps": 200,
        "overrides": {"crossed_wheels": True, "motor_gains": [1.0, 0.5]},
    }
    results = load_results(run_dir)
    assert [s["track"] for s in results["subtasks"]] == ["straight", "zero"]
    assert results["subtasks"][1]["overrides"] == {
        "crossed_wheels": True,
        "motor_gains": [1.0, 0.5],
    }


def test_unknown_scene_in_a_schedule_is_refused_before_anything_starts(tiny_up, tmp_path) -> None:
    cfg = tmp_path / "exp.toml"
    cfg.write_text(
        '[experiment]\nschedule = "bad"\n[schedules.bad]\n'
        'subtasks = [{ track = "straight", steps = 10, overrides = { scene = "neon" } }]\n'
    )
    proc, run_dir = tiny_up("--config", str(cfg))
    assert proc.returncode == 2
    assert "neon" in proc.stderr and "inverted" in proc.stderr  # names the known scenes
    assert not (run_dir / "logs").exists()
