"""`trackshift up` end to end: three processes over Zenoh on loopback, results.json."""

from __future__ import annotations

import csv
import re

import pytest

from services.common.statefile import LEARNER_FILE
from services.evaluator.metrics_csv import COLUMNS, METRICS
from tests.integration.conftest import history_figures, load_results

pytestmark = [pytest.mark.slow, pytest.mark.timeout(600)]


def check_schema(results: dict) -> None:
    assert results["schema"] == "trackshift.results/3"
    assert [s["track"] for s in results["subtasks"]] == ["straight", "zero", "slalom"]
    for s in results["subtasks"]:
        assert s["train_steps"] == 3000
        assert s["history"]["steps"] == 3000
        assert s["last_policy"]["eval_steps"] == 500
        assert s["last_policy"]["steps"] == 500
        for part in ("history", "last_policy"):
            assert set(s[part]) >= {"sum_reward", "episodes", "mean_episode_return",
                                    "reward_per_step"}  # fmt: skip
            assert s[part]["episodes"] >= 1
    total = sum(s["history"]["sum_reward"] for s in results["subtasks"])
    assert results["overall"]["history"]["sum_reward"] == pytest.approx(total)


@pytest.mark.parametrize(
    ("preset", "transport"), [("qtable", "zenoh"), ("qtable-speedy", "inproc")]
)
def test_up_writes_results_for_each_qtable_preset(tiny_up, preset, transport) -> None:
    proc, run_dir = tiny_up("--preset", preset, "--seed", "1", "--transport", transport)
    assert proc.returncode == 0, proc.stderr[-3000:]
    results = load_results(run_dir)
    check_schema(results)
    assert results["preset"] == preset and results["seed"] == 1
    assert "overall" in proc.stdout  # the paper-style table is printed
    assert "backward transfer (BWT)" in proc.stdout  # and the summary after it
    assert f"trackshift report {run_dir}" in proc.stdout
    # metrics.csv: a row per 500-step training window and per matrix cell, among others.
    with (run_dir / METRICS).open(newline="") as f:
        table = list(csv.DictReader(f))
    assert tuple(table[0]) == COLUMNS
    kinds = [row["kind"] for row in table]
    assert kinds.count("train") == 3 * 3000 // 500 and kinds.count("matrix") == 12
    assert kinds.count("episode") == sum(s["history"]["episodes"] for s in results["subtasks"])
    if transport == "zenoh":  # three services, three OS processes (each log line has its pid)
        pids = set()
        for name in ("simulator", "learner", "evaluator"):
            log = (run_dir / "logs" / f"{name}.log").read_text()
            pids |= set(re.findall(rf" {name} \[pid (\d+)\]", log))
        assert len(pids) == 3
    else:  # one process, the three cores' log lines in one file
        log = (run_dir / "logs" / "inproc.log").read_text()
        assert all(f"trackshift.inproc.{name}" in log for name in ("simulator", "learner"))
    assert (run_dir / "config.json").exists()
    assert (run_dir / LEARNER_FILE).exists()
    # The Rerun recording: valid, with one reward row per training step and every evaluation.
    from trackshift.tools.rrd import read_contents, verify_recording

    (rrd,) = sorted((run_dir / "recordings").glob("*.rrd"))
    ok, message = verify_recording(rrd)
    assert ok, message
    contents = read_contents(rrd)
    assert contents.recording_id == results["run_id"]
    assert contents.rows["train/reward"] == 3 * 3000
    assert contents.rows["train/camera"] == 3 * 3000 // 10
    evals = {"/".join(k.split("/")[1:3]) for k in contents.rows if k.startswith("eval/")}
    assert len(evals) == 12  # the untrained and three frozen policies on three settings
    # The matrix (schema 2): rows v0 and after each sub-task, one column per setting.
    matrix = results["matrix"]
    assert len(matrix["rows"]) == 4 and all(len(r) == 3 for r in matrix["reward_per_step"])
    for i, s in enumerate(results["subtasks"]):
        assert matrix["reward_per_step"][i + 1][i] == pytest.approx(
            s["last_policy"]["reward_per_step"]
        )
    assert results["transfer"] is not None


def test_same_seed_same_history_other_seed_differs(tiny_up) -> None:
    # In process: the cores are the same as over Zenoh (tests/integration/test_transports.py).
    inproc = ("--transport", "inproc")
    small = {"steps": 1000, "evals": 200}
    a, dir_a = tiny_up("--preset", "qtable", "--seed", "7", *inproc, name="a", **small)
    b, dir_b = tiny_up("--preset", "qtable", "--seed", "7", *inproc, name="b", **small)
    c, dir_c = tiny_up("--preset", "qtable", "--seed", "8", *inproc, name="c", **small)
    for proc in (a, b, c):
        assert proc.returncode == 0, proc.stderr[-3000:]
    ra, rb, rc = (load_results(d) for d in (dir_a, dir_b, dir_c))
    assert history_figures(ra) == history_figures(rb)
    assert [s["last_policy"] for s in ra["subtasks"]] == [s["last_policy"] for s in rb["subtasks"]]
    assert history_figures(ra) != history_figures(rc)


def test_bad_option_refused_before_anything_starts(tiny_up, tmp_path) -> None:
    proc, run_dir = tiny_up("--preset", "no-such-preset")
    assert proc.returncode == 2
    assert "preset" in proc.stderr and "qtable" in proc.stderr  # names the field and the choices
    assert not (run_dir / "logs").exists()
    bad = tmp_path / "bad.toml"
    bad.write_text("[learner]\nlr = -1.0\n")
    proc, _ = tiny_up("--config", str(bad), name="bad")
    assert proc.returncode == 2 and "lr" in proc.stderr
