"""experiments/benchmark/run.py and shifts.py: every experiment file they write resolves as
the services resolve it (schedule, world overrides, mixes, learner and evaluator fields), and
the study is laid out as documented."""

from __future__ import annotations

import importlib.util
import sys
import tomllib
from pathlib import Path
from types import ModuleType
from typing import Any

import pytest

from services.common.config_file import merge
from trackshift.experiment import resolve_experiment

HERE = Path(__file__).resolve().parents[2] / "experiments" / "benchmark"


def _load(name: str) -> ModuleType:
    sys.path.insert(0, str(HERE))  # the scripts import toml_text beside them
    try:
        spec = importlib.util.spec_from_file_location(f"benchmark_{name}", HERE / f"{name}.py")
        assert spec is not None and spec.loader is not None
        module = importlib.util.module_from_spec(spec)
        sys.modules[spec.name] = module
        spec.loader.exec_module(module)
        return module
    finally:
        sys.path.remove(str(HERE))


run = _load("run")
shifts = _load("shifts")


def _resolve(text: str, preset: str, seed: int) -> Any:
    doc = merge(tomllib.loads(text), {"experiment": {"preset": preset, "seed": seed}})
    return resolve_experiment(doc)


def test_every_benchmark_and_search_run_resolves() -> None:
    jobs = run.benchmark_jobs(Path("/out"), 1) + run.search_jobs(Path("/out"))
    for job in jobs:
        exp = _resolve(job.config, job.preset, job.seed)
        # the study's evaluation in every run: 5 blocks, varied starts, 500-step windows
        assert exp.evaluator.eval_blocks == 5, job.run_dir
        assert exp.evaluator.eval_overrides() == {"start_offset": 0.005, "start_heading_deg": 10.0}
        assert exp.document["evaluator"]["curve_window"] == 500
        # no periodic snapshots, as the study's first runs (before the learning curve's default)
        assert exp.learner.config.snapshot_period == 0, job.run_dir
        assert exp.evaluator.curve_steps == 1000, job.run_dir
        subtasks = exp.document["experiment"]["schedule"]["subtasks"]
        expected = {"arms": 6, "search": 6}.get(job.run_dir.parts[2])
        if expected is None:  # references: one phase alone, or the mix and its one-step phases
            expected = 4 if job.run_dir.parts[3] == "multitask" else 1
        assert len(subtasks) == expected, job.run_dir
    searched = [j for j in jobs if "search" in j.run_dir.parts]
    lambdas = {_resolve(j.config, j.preset, j.seed).document["learner"].get("ewc_lambda")
               for j in searched if j.preset == "dqn-ewc"}  # fmt: skip
    assert lambdas == {10.0, 100.0, 1000.0}


def test_the_study_s_layout_and_its_references() -> None:
    jobs = run.benchmark_jobs(Path("/out"), 2)
    dirs = [str(j.run_dir) for j in jobs]
    assert len(jobs) == 2 * (len(run.ARMS) + len(run.SETTINGS) + 1)
    assert dirs[0] == "/out/arms/dqn-online/seed1"  # seed by seed across the arms
    assert dirs[-1] == "/out/references/multitask/seed2"
    only = run.benchmark_jobs(Path("/out"), 1, ["dqn-er"])
    assert [str(j.run_dir) for j in only] == ["/out/arms/dqn-er/seed1"]
    multi = tomllib.loads(run.multitask_config())["schedules"]["multitask"]["subtasks"]
    # the mix for the schedule's whole length, then one one-step phase per setting
    assert multi[0]["steps"] == 2 * len(run.SETTINGS) * run.PHASE_STEPS
    assert multi[0]["overrides"]["mix"] == list(run.SETTINGS.values())
    assert [t["steps"] for t in multi[1:]] == [1] * len(run.SETTINGS)
    assert [t["overrides"] for t in multi[1:]] == list(run.SETTINGS.values())


def test_the_revisit_settings_are_the_driver_s() -> None:
    from services.common.schedule import REVISIT_SETTINGS, REVISIT_STEPS

    assert list(REVISIT_SETTINGS) == list(run.SETTINGS.values())
    assert run.PHASE_STEPS == REVISIT_STEPS


@pytest.mark.parametrize("name", list(shifts.CANDIDATES))
def test_every_shift_probe_resolves(name: str) -> None:
    exp = _resolve(shifts.experiment_file(name, 100, 20), "dqn-er", 1)
    assert exp.document["experiment"]["eval_steps"] == 20
    assert exp.learner.config.snapshot_period == 0
    subtasks = tomllib.loads(shifts.experiment_file(name, 100, 20))["schedules"]["probe"]
    assert subtasks["subtasks"][0]["overrides"] == shifts.CANDIDATES[name]
    assert len(subtasks["subtasks"]) == 1 + len(shifts.CANDIDATES)
