"""experiments/task-free/run.py and summary.py: every run it asks for resolves with the boundary
mode and detector it is filed under, the benchmark's announced runs are not run again, arms
without a chosen setting wait, and the summary reads only the runs filed where they belong."""

from __future__ import annotations

import json
import shutil
import tomllib
from pathlib import Path
from typing import Any

import pytest

from services.common.config_file import merge
from tests.experiments.scripts import load_script
from trackshift.experiment import resolve_experiment

SAMPLE = Path(__file__).resolve().parents[2] / "results" / "benchmark" / "arms" / "dqn-er" / "seed1"


run = load_script("task-free", "run")
summary = load_script("task-free", "summary")
CHOSEN = {"er-agem": {"episodic_size": 1000}, "er-gem": {"episodic_size": 3000},
          "dqn-ewc": {"ewc_lambda": 100.0}}  # fmt: skip


def _resolve(job: Any) -> Any:
    doc = merge(tomllib.loads(job.config), {"experiment": {"preset": job.preset, "seed": job.seed}})
    return resolve_experiment(doc)


def test_every_run_resolves_under_the_mode_and_schedule_it_is_filed_as(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    monkeypatch.setattr(run.bench, "chosen", lambda arm: dict(CHOSEN.get(arm, {})))
    jobs = run.jobs(Path("/out"), seeds=1)
    # 6 arms x (revisit: detected, none; appearance: the three), the benchmark's runs not again
    assert len(jobs) == len(run.CL_ARMS) * 5
    assert str(jobs[0].run_dir) == "/out/revisit/detected/er-agem/seed1"
    for job in jobs:
        _, schedule, mode, arm, _ = job.run_dir.parts[1:]
        assert (schedule, mode) != ("revisit", "announced")
        assert job.preset == arm
        exp = _resolve(job)
        learner = exp.learner.config
        assert learner.boundaries == mode, job.run_dir
        if mode == "detected":
            assert learner.detector == "wasserstein"
            assert learner.detector_settings  # the detector's defaults, listed
        else:
            assert not learner.detector_settings
        assert exp.sim.schedule.name == schedule
        assert exp.evaluator.eval_blocks == 5  # the benchmark's evaluation
        assert learner.snapshot_period == 0
        for key, value in CHOSEN.get(arm, {}).items():
            assert exp.document["learner"][key] == value, job.run_dir
    phases = {j.run_dir.parts[2]: len(_resolve(j).sim.schedule.subtasks) for j in jobs}
    assert phases == {"revisit": 6, "appearance": 3}


def test_arms_the_search_has_not_chosen_for_wait(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(run.bench, "chosen", lambda arm: {})
    assert run.unchosen() == ["er-agem", "er-gem", "dqn-ewc"]
    arms = {j.preset for j in run.jobs(Path("/out"), seeds=2)}
    assert arms == {"dqn-gem", "dqn-agem", "dqn-nsr"}


def _file_run(
    dest: Path, preset: str, mode: str, seed: int = 1, mode_in_config: bool = True
) -> Path:
    """The committed dqn-er run, refiled as ``preset`` under ``mode``."""
    target = dest / f"seed{seed}"
    shutil.copytree(SAMPLE, target)
    results = json.loads((target / "results.json").read_text())
    (target / "results.json").write_text(json.dumps({**results, "preset": preset}))
    config = json.loads((target / "config.json").read_text())
    if mode_in_config:
        config["learner"]["boundaries"] = mode
    (target / "config.json").write_text(json.dumps(config))
    return target


def test_the_summary_reads_each_cell_s_runs_and_refuses_misfiled_ones(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    bench_dir, dest = tmp_path / "benchmark", tmp_path / "task-free"
    # the benchmark's runs predate the boundaries field: announced by default
    for seed in (1, 2):
        _file_run(
            bench_dir / "arms" / "dqn-gem", "dqn-gem", "announced", seed, mode_in_config=False
        )
    _file_run(dest / "revisit" / "detected" / "dqn-gem", "dqn-gem", "detected")
    _file_run(dest / "revisit" / "none" / "dqn-gem", "dqn-agem", "none")  # another preset's
    code = summary.print_summary(dest, bench_dir, ("dqn-gem",), ("revisit",), run.MODES, 2)
    out = capsys.readouterr().out
    row = next(line for line in out.splitlines() if line.startswith("| `dqn-gem`"))
    final = json.loads((SAMPLE / "results.json").read_text())["transfer"]["final_average"]
    cells = [c.strip() for c in row.split("|")[2:-1]]
    assert cells[0] == f"{final:.3f} [{final:.3f}, {final:.3f}] (2)"  # two equal runs
    assert cells[1] == f"{final:.3f} (1 run)"
    assert cells[2] == "-"  # the misfiled run is not counted
    # revisit revisits each setting: the loss before the revisit, from the matrix, follows
    doc = json.loads((SAMPLE / "results.json").read_text())
    grid, subs = doc["matrix"]["reward_per_step"], doc["subtasks"]
    loss = sum(grid[j + 1][j] - grid[j + 3][j] for j in range(3)) / 3  # S1-S3 come back 3 later
    assert [s["overrides"] for s in subs[:3]] == [s["overrides"] for s in subs[3:]]
    assert cells[6] == f"{loss:.3f} [{loss:.3f}, {loss:.3f}] (2)"
    assert "announced loss before revisit" in out
    assert cells[9] == "-"  # one detected run: no interval for the probability
    assert "a run of dqn-agem with boundaries none, filed as dqn-gem none" in out
    # seed 2 of the detected cell was never started; a started, unfinished one says so apart
    assert f"{dest / 'revisit' / 'detected' / 'dqn-gem' / 'seed2'}: not run yet" in out
    assert code == 0
    assert (
        summary.print_summary(
            tmp_path / "no", tmp_path / "no", ("dqn-gem",), ("revisit",), run.MODES, 1
        )
        == 1
    )


def test_every_mode_is_read_back_from_the_config_its_runs_resolve_to(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    monkeypatch.setattr(run.bench, "chosen", lambda arm: dict(CHOSEN.get(arm, {})))
    modes = (*run.MODES, *run.EXTRA_MODES)
    jobs = run.jobs(Path("/out"), seeds=1, modes=modes)
    seen = set()
    for job in jobs:
        mode = job.run_dir.parts[3]
        assert summary.mode_of(_resolve(job).document["learner"]) == mode, job.run_dir
        seen.add(mode)
    assert seen == set(modes)
    recognised = [j for j in jobs if j.run_dir.parts[3] == "recognised"]
    assert all(_resolve(j).learner.config.recognise for j in recognised)
    assert summary.mode_of({"preset": "dqn-gem"}) == "announced"  # from before the field
    assert summary.mode_of(None) is None
