"""A whole run whose learner acts in several training envs at once (``train_envs`` > 1), over
real processes: it completes, repeats bit for bit, and spreading the envs over simulator
processes (``sim_processes``) changes nothing of what is learned."""

from __future__ import annotations

import json

import pytest

from tests.integration.conftest import history_figures, load_results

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
    for name, envs, processes in (
        ("a", 2, 2),
        ("b", 2, 2),
        ("one_process", 2, 1),
        ("single", 1, 1),
    ):
        cfg = tmp_path / f"{name}.toml"
        cfg.write_text(config(envs, processes))
        proc, run_dir = tiny_up("--preset", "dqn-er", "--seed", "3", "--config", str(cfg),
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
    # repeatable, and the same whether the envs share a simulator process or not
    for other in ("b", "one_process"):
        results = runs[other][0]
        assert history_figures(results) == history_figures(a), other
        assert [s["last_policy"] for s in results["subtasks"]] == [
            s["last_policy"] for s in a["subtasks"]
        ], other
    # and the second env changes what is learned (it is not ignored)
    single = runs["single"][0]
    assert [s["last_policy"] for s in single["subtasks"]] != [
        s["last_policy"] for s in a["subtasks"]
    ]
