"""A whole run whose learner acts in several training envs at once (``train_envs`` > 1), over
real processes: it completes, and spreading the envs over simulator processes
(``sim_processes``), or running every core in one process, changes nothing of what is learned:
the results equal but for their timing."""

from __future__ import annotations

import json

import pytest

from tests.integration.conftest import load_results

pytestmark = [pytest.mark.slow, pytest.mark.timeout(900)]

STEPS, EVALS = 120, 30  # each sub-task's steps, over all envs


def config(envs: int, processes: int) -> str:
    return f"""
[experiment]
train_envs = {envs}
sim_processes = {processes}
[evaluator]
matrix = false
record = false
"""


def test_two_envs_complete_repeat_and_do_not_depend_on_the_process_split(tiny_up, tmp_path):
    runs = {}
    for name, envs, processes, transport in (
        ("a", 2, 2, "zenoh"),  # two simulator processes
        ("one_process", 2, 1, "inproc"),  # every core in one process
        ("single", 1, 1, "inproc"),
    ):
        cfg = tmp_path / f"{name}.toml"
        cfg.write_text(config(envs, processes))
        proc, run_dir = tiny_up("--preset", "dqn-er", "--seed", "3", "--config", str(cfg),
                                "--run-id", f"envs-{envs}", "--transport", transport,
                                name=name, steps=STEPS, evals=EVALS)  # fmt: skip
        assert proc.returncode == 0, proc.stderr[-3000:]
        runs[name] = (load_results(run_dir), run_dir)
    a, dir_a = runs["a"]
    assert (dir_a / "logs" / "simulator-1.log").exists()  # the second shard ran
    learner = json.loads((dir_a / "stats" / "learner.json").read_text())
    assert learner["steps"] == learner["updates"] == 3 * STEPS  # one update per env step
    assert learner["rejected"] == {}
    for s in a["subtasks"]:
        assert s["history"]["steps"] == STEPS // 2  # the first env's share
        assert s["last_policy"]["steps"] == EVALS
    assert a["timing"]["train_envs"] == 2 and a["timing"]["env_steps_per_s"] > 0
    # The same results, but for their timing, whether the envs share a process or not (and
    # over Zenoh or by direct calls): what is learned does not depend on the process split.
    one = runs["one_process"][0]
    assert {k: v for k, v in one.items() if k != "timing"} == {
        k: v for k, v in a.items() if k != "timing"
    }
    assert (runs["one_process"][1] / "episodes.csv").read_text() == (
        dir_a / "episodes.csv"
    ).read_text()
    # and the second env changes what is learned (it is not ignored)
    single = runs["single"][0]
    assert [s["last_policy"] for s in single["subtasks"]] != [
        s["last_policy"] for s in a["subtasks"]
    ]
