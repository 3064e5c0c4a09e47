"""Every deep preset end to end through `trackshift up` on a tiny budget; the realtime clock."""

from __future__ import annotations

import json

import pytest

from services.learner.presets import PRESETS
from tests.integration.conftest import load_results

pytestmark = [pytest.mark.slow, pytest.mark.timeout(400)]

FAST = """
[evaluator]
matrix = false
record = false
"""


DEEP = [name for name, config in PRESETS.items() if config.algorithm != "qtable"]


@pytest.mark.parametrize("preset", DEEP)
def test_every_deep_preset_completes_a_run(tiny_up, tmp_path, preset) -> None:
    # In process: the same cores as over Zenoh (tests/integration/test_transports.py), which
    # runs four of these presets over both.
    cfg = tmp_path / "fast.toml"
    cfg.write_text(FAST)
    proc, run_dir = tiny_up("--preset", preset, "--config", str(cfg), "--transport", "inproc",
                            steps=60, evals=40)  # fmt: skip
    assert proc.returncode == 0, proc.stderr[-3000:]
    results = load_results(run_dir)
    assert results["preset"] == preset
    assert len(results["subtasks"]) == 3
    for s in results["subtasks"]:
        assert s["history"]["steps"] == 60 and s["last_policy"]["steps"] == 40
    resolved = json.loads((run_dir / "config.json").read_text())
    assert resolved["learner"]["algorithm"] == ("double" if preset == "ddqn-er" else "dqn")


def test_algorithm_option_switches_to_double_dqn(tiny_up, tmp_path) -> None:
    cfg = tmp_path / "fast.toml"
    cfg.write_text(FAST)
    proc, run_dir = tiny_up("--preset", "dqn-er", "--algorithm", "double", "--config", str(cfg),
                            "--transport", "inproc", steps=30, evals=20)  # fmt: skip
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert json.loads((run_dir / "config.json").read_text())["learner"]["algorithm"] == "double"


def test_realtime_clock_completes_a_run_and_reports_its_ticks(tiny_up, tmp_path) -> None:
    cfg = tmp_path / "fast.toml"
    cfg.write_text(FAST)
    proc, run_dir = tiny_up("--preset", "qtable", "--realtime", "--config", str(cfg),
                            steps=15, evals=5)  # fmt: skip
    assert proc.returncode == 0, proc.stderr[-3000:]
    results = load_results(run_dir)
    assert all(s["history"]["steps"] == 15 for s in results["subtasks"])
    clock = json.loads((run_dir / "stats" / "simulator.json").read_text())["realtime"]
    # Every training step is a tick; evaluation envs tick on the same clock. How close the rate
    # is to 5 Hz is measured by the benchmarks (no wall-clock bound in tests).
    assert clock["ticks"] >= 3 * 15
    assert {"rate_hz", "lateness_p50_s", "lateness_p99_s", "missed_commands"} <= set(clock)
    # The learner reports the training steps whose applied action (Frame.applied_action) was a
    # held one other than its command; each of them is a tick that missed its command.
    learner = json.loads((run_dir / "stats" / "learner.json").read_text())
    assert type(learner["held_actions"]) is int
    assert 0 <= learner["held_actions"] <= clock["missed_commands"]
    assert learner["rejected"] == {}  # the frames with the field decode everywhere
