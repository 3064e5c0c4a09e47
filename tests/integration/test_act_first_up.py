"""`[learner] act_first = true` through `trackshift up`: a complete run over Zenoh (where the
updates overlap the simulator's step), repeated bit for bit by the in-process runner."""

from __future__ import annotations

import json

import pytest

from services.common.statefile import LEARNER_FILE
from tests.integration.conftest import history_figures, load_results

pytestmark = [pytest.mark.slow, pytest.mark.timeout(600)]

FAST = """
[evaluator]
matrix = false
record = false
"""
STEPS, EVALS = 150, 20


def test_act_first_run_completes_and_repeats_bit_for_bit(tiny_up, tmp_path) -> None:
    on = tmp_path / "act_first.toml"
    on.write_text(FAST + "\n[learner]\nact_first = true\n")
    off = tmp_path / "fast.toml"
    off.write_text(FAST)
    common = ("--preset", "dqn-er", "--seed", "3")
    runs = {}
    for name, cfg, transport in (("a", on, "zenoh"), ("b", on, "inproc"), ("plain", off, "inproc")):
        proc, run_dir = tiny_up(*common, "--config", str(cfg), "--transport", transport,
                                name=name, steps=STEPS, evals=EVALS)  # fmt: skip
        assert proc.returncode == 0, proc.stderr[-3000:]
        runs[name] = (load_results(run_dir), run_dir)
    a, dir_a = runs["a"]
    b, _ = runs["b"]
    plain, _ = runs["plain"]
    assert json.loads((dir_a / "config.json").read_text())["learner"]["act_first"] is True
    assert [s["track"] for s in a["subtasks"]] == ["straight", "zero", "slalom"]
    for s in a["subtasks"]:
        assert s["history"]["steps"] == STEPS and s["last_policy"]["steps"] == EVALS
    assert (dir_a / LEARNER_FILE).exists()
    assert history_figures(a) == history_figures(b)
    assert [s["last_policy"] for s in a["subtasks"]] == [s["last_policy"] for s in b["subtasks"]]
    # The option reaches the learner: the other order learns (and acts) otherwise.
    assert history_figures(a) != history_figures(plain)
