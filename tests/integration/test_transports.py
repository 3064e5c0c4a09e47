"""The in-process runner and the Zenoh lockstep run are the same experiment: for the same seed
and config, ``trackshift up --transport inproc`` writes a ``results.json`` equal in every figure
but its timing to the one the three Zenoh processes write (and the same ``episodes.csv``),
because both drive the same three cores; only the wiring differs."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import pytest

from tests.integration.conftest import run_cli

CASES = {
    # preset, extra experiment lines, training steps per sub-task, evaluation steps
    "qtable": ("qtable", "", 300, 60),
    "dqn-er": ("dqn-er", "", 60, 30),
    "dqn-agem": ("dqn-agem", "", 40, 20),
    "dqn-nsr": ("dqn-nsr", "", 40, 20),
    # Blocks on freshly seeded envs, varied starts and a revisited setting.
    "blocks": (
        "qtable",
        'schedule = "back"\n[evaluator]\neval_blocks = 3\n'
        "eval_start_offset = 0.005\neval_start_heading_deg = 10.0\ncurve_window = 70\n"
        '[schedules.back]\nsubtasks = [{ track = "straight", steps = 1 }, '
        '{ track = "straight", steps = 1, overrides = { scene = "inverted" } }, '
        '{ track = "straight", steps = 1 }]\n',
        200,
        60,
    ),
}
"""Two training envs over two simulator processes against one process:
tests/integration/test_train_envs_run.py."""


def _run(tmp_path: Path, name: str, case: str, *transport: str) -> dict[str, Any]:
    preset, extra, steps, evals = CASES[case]
    config = tmp_path / f"{name}.toml"
    # The same run id: it names the run in results.json, so the two are compared whole.
    config.write_text(f'[experiment]\nrun_id = "same-{case}"\npreset = "{preset}"\nseed = 3\n'
                      f"train_steps = {steps}\neval_steps = {evals}\n{extra}")  # fmt: skip
    run_dir = tmp_path / name
    proc = run_cli("up", "--config", str(config), "--out", str(run_dir), "--quiet",
                   *transport, timeout=400)  # fmt: skip
    assert proc.returncode == 0, proc.stderr[-3000:]
    results = json.loads((run_dir / "results.json").read_text())
    results["episodes.csv"] = (run_dir / "episodes.csv").read_text()
    return results


@pytest.mark.slow
@pytest.mark.timeout(900)
@pytest.mark.parametrize("case", sorted(CASES))
def test_in_process_results_equal_the_zenoh_lockstep_runs(tmp_path: Path, case: str) -> None:
    over_zenoh = _run(tmp_path, "zenoh", case)
    in_process = _run(tmp_path, "inproc", case, "--transport", "inproc")
    timing = over_zenoh.pop("timing"), in_process.pop("timing")
    assert over_zenoh == in_process
    # Not vacuous: both trained and evaluated every sub-task the schedule has.
    assert all(t["train_steps"] > 0 and t["eval_steps"] > 0 for t in timing)
    assert len(over_zenoh["subtasks"]) == 3 and over_zenoh["matrix"]
    if case == "blocks":
        assert over_zenoh["setting_of_column"] == [0, 1, 0]
        assert all(len(b) == 3 for row in over_zenoh["matrix_blocks"] for b in row)
        assert [p[0] for p in over_zenoh["train_curve"][0]] == [70, 140, 200]


@pytest.mark.timeout(120)
@pytest.mark.parametrize(
    ("extra", "message"),
    [
        (["--listen", "tcp/127.0.0.1:7447"], "--listen"),
        (["--realtime"], "lockstep only"),
    ],
)
def test_what_an_in_process_run_cannot_do_is_refused(
    tmp_path: Path, extra: list[str], message: str
) -> None:
    proc = run_cli("up", "--transport", "inproc", "--train-steps", "50", "--out",
                   str(tmp_path / "run"), "--quiet", *extra, timeout=100)  # fmt: skip
    assert proc.returncode == 2, proc.stderr
    assert message in proc.stderr and "Traceback" not in proc.stderr
    assert not (tmp_path / "run" / "results.json").exists()
