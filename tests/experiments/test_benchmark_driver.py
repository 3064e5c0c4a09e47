"""experiments/benchmark/run.py and shifts.py: every experiment file they write resolves as
the services resolve it (schedule, world overrides, mixes, learner and evaluator fields), and
the study is laid out as documented."""

from __future__ import annotations

import argparse
import tomllib
from datetime import UTC, datetime, timedelta
from pathlib import Path
from typing import Any

import pytest

from services.common.config_file import merge
from tests.experiments.scripts import load_script
from trackshift.experiment import resolve_experiment

run = load_script("benchmark", "run")
shifts = load_script("benchmark", "shifts")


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


def test_a_diverged_run_is_finished_and_collect_keeps_the_record(tmp_path: Path) -> None:
    out, dest = tmp_path / "runs", tmp_path / "results"
    bad = out / "search" / "dqn-ewc-ewc_lambda1000" / "seed101"
    (bad / "logs").mkdir(parents=True)
    (bad / "config.json").write_text("{}")
    (bad / "logs" / "inproc.log").write_text(
        "step 40000\nERROR run stopped: loss is inf at step 40163 (the learner diverged)\n"
    )
    fine = out / "search" / "dqn-ewc-ewc_lambda10" / "seed101"
    (fine / "logs").mkdir(parents=True)
    (fine / "logs" / "inproc.log").write_text("all well\n")
    (fine / "results.json").write_text("{}")
    pending = out / "search" / "dqn-ewc-ewc_lambda100" / "seed101"
    (pending / "logs").mkdir(parents=True)
    (pending / "logs" / "inproc.log").write_text("step 100\n")
    assert run.Job(bad, "dqn-ewc", 101, "").done()
    assert run.Job(fine, "dqn-ewc", 101, "").done()
    assert not run.Job(pending, "dqn-ewc", 101, "").done()
    run.collect(out, dest)
    # the search is collected beside the benchmark, so that a report of dest is the benchmark's
    assert not (dest / "search").exists()
    kept = tmp_path / "results-search" / "dqn-ewc-ewc_lambda1000" / "seed101"
    assert (
        tmp_path / "results-search" / "dqn-ewc-ewc_lambda10" / "seed101" / "results.json"
    ).exists()
    assert (kept / "diverged.txt").read_text() == (
        "ERROR run stopped: loss is inf at step 40163 (the learner diverged)\n"
    )
    assert (kept / "config.json").exists() and not (kept / "logs").exists()
    assert run._diverged(kept) and run.Job(kept, "dqn-ewc", 101, "").done()
    assert not (tmp_path / "results-search" / "dqn-ewc-ewc_lambda100").exists()
    # and a search run once collected there counts as done
    job = run.Job(bad, "dqn-ewc", 101, "")
    assert run.collected_copy(job, out, dest) == kept
    assert run.job_state(job, out, dest) == "diverged"
    # the record, once collected, is kept as it is, like any collected file
    (bad / "logs" / "inproc.log").write_text(
        "ERROR run stopped: loss is nan at step 2 (diverged)\n"
    )
    assert run.collect(out, dest) == 1
    assert "loss is inf at step 40163" in (kept / "diverged.txt").read_text()


def test_status_counts_each_group_s_runs_by_state(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out, dest = tmp_path / "runs", tmp_path / "results"
    jobs = run.benchmark_jobs(out, 3, ["dqn-er"])
    (jobs[0].run_dir).mkdir(parents=True)
    (jobs[0].run_dir / "results.json").write_text("{}")
    (jobs[1].run_dir / "logs").mkdir(parents=True)  # started, unfinished
    collected = dest / jobs[2].run_dir.relative_to(out)  # only its collected copy is left
    collected.mkdir(parents=True)
    (collected / "diverged.txt").write_text("ERROR run stopped: loss is nan at step 7\n")
    totals = run.status(jobs, out, dest)
    assert totals == {"finished": 1, "partial": 1, "diverged": 1}
    lines = capsys.readouterr().out.splitlines()
    assert lines == ["arms/dqn-er  1 diverged, 1 finished, 1 partial",
                     "3 runs: 1 diverged, 1 finished, 1 partial"]  # fmt: skip
    assert run.status(jobs, out) == {"finished": 1, "partial": 1, "to run": 1}


def test_searched_arms_without_a_chosen_setting_are_named(monkeypatch: pytest.MonkeyPatch) -> None:
    jobs = run.benchmark_jobs(Path("/out"), 1)
    monkeypatch.setattr(
        run, "chosen", lambda arm: {"episodic_size": 1000} if arm == "er-agem" else {}
    )
    assert run.unchosen(jobs) == ["dqn-ewc", "er-gem"]
    assert run.unchosen(run.benchmark_jobs(Path("/out"), 1, ["dqn-er", "references"])) == []
    assert run.unchosen(run.search_jobs(Path("/out"))) == []  # the search runs each setting


def test_runs_already_collected_are_not_run_again(tmp_path: Path) -> None:
    out, dest = tmp_path / "runs", tmp_path / "results"
    jobs = run.benchmark_jobs(out, 4, ["dqn-er"])
    finished = dest / jobs[0].run_dir.relative_to(out)  # collected, its run directory gone
    finished.mkdir(parents=True)
    (finished / "results.json").write_text("{}")
    diverged = dest / jobs[1].run_dir.relative_to(out)
    diverged.mkdir(parents=True)
    (diverged / "diverged.txt").write_text("ERROR run stopped: loss is inf at step 9\n")
    unfinished = dest / jobs[2].run_dir.relative_to(out)  # a copy without results is not done
    unfinished.mkdir(parents=True)
    (unfinished / "config.json").write_text("{}")
    assert run.not_collected(jobs, out, dest) == jobs[2:]
    assert run.not_collected(jobs, out, tmp_path / "nothing") == jobs


def test_run_uncollected_runs_nothing_already_collected(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out, dest = tmp_path / "runs", tmp_path / "results"
    jobs = run.benchmark_jobs(out, 1, ["dqn-er"])
    for job in jobs:
        copy = dest / job.run_dir.relative_to(out)
        copy.mkdir(parents=True)
        (copy / "results.json").write_text("{}")
    assert run.run_uncollected(jobs, out, dest, 1) == 0
    assert capsys.readouterr().out.splitlines() == [
        f"already collected in {dest}, skipped: 1 of 1 runs",
        "0 of 0 runs finished; 0 to run",
    ]
    assert not out.exists()  # nothing was started


def test_collect_copies_new_runs_and_never_overwrites_a_collected_one(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out, dest = tmp_path / "runs", tmp_path / "results"
    first, second = out / "arms" / "dqn-er" / "seed1", out / "arms" / "dqn-er" / "seed2"
    for run_dir in (first, second):
        run_dir.mkdir(parents=True)
        (run_dir / "results.json").write_text(f'{{"run": "{run_dir.name}"}}')
        (run_dir / "episodes.csv").write_text("episode\n1\n")
    assert run.collect(out, dest) == 0
    assert capsys.readouterr().out.endswith(f"runs collected into {dest}: 2 new, 0 already "
                                            "there, 0 diverged recorded\n")  # fmt: skip
    assert (dest / "arms" / "dqn-er" / "seed1" / "results.json").read_text() == '{"run": "seed1"}'
    # a rerun in the run directory that came out differently: the committed copy stands
    (second / "results.json").write_text('{"run": "again"}')
    assert run.collect(out, dest) == 1
    printed = capsys.readouterr().out
    assert "seed2: results.json differ from" in printed
    assert printed.endswith(f"runs collected into {dest}: 0 new, 1 already there, 0 diverged "
                            "recorded, 1 differing from the copy there (kept)\n")  # fmt: skip
    assert (dest / "arms" / "dqn-er" / "seed2" / "results.json").read_text() == '{"run": "seed2"}'


def test_status_gives_each_group_s_median_wall_time(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "runs"
    jobs = run.benchmark_jobs(out, 4, ["dqn-er"])
    walls = ['{"timing": {"train_wall_s": 300.0}}', '{"timing": {"train_wall_s": 500.0}}',
             '{"timing": {"train_wall_s": "fast"}}']  # fmt: skip
    for job, text in zip(jobs, walls, strict=False):
        job.run_dir.mkdir(parents=True)
        (job.run_dir / "results.json").write_text(text)
    run.status(jobs, out)
    lines = capsys.readouterr().out.splitlines()
    # the third run's timing is not a number: it counts as finished but not in the median
    assert lines[0] == "arms/dqn-er  3 finished, 1 to run (median 400 s a run)"
    assert run.train_wall_s(jobs[2], out) is None and run.train_wall_s(jobs[3], out) is None


def _finish(job: Any, wall_s: float) -> None:
    job.run_dir.mkdir(parents=True)
    (job.run_dir / "results.json").write_text(f'{{"timing": {{"train_wall_s": {wall_s}}}}}')


def test_each_run_is_expected_to_take_its_cell_s_median_time(tmp_path: Path) -> None:
    out = tmp_path / "runs"
    er = run.benchmark_jobs(out, 4, ["dqn-er"])
    online = run.benchmark_jobs(out, 2, ["dqn-online"])
    assert run.expected_wall_s(er + online, out) == {job: 0.0 for job in er + online}  # unknown
    for job, wall in zip(er, (300.0, 500.0, 900.0), strict=False):
        _finish(job, wall)
    expected = run.expected_wall_s(er + online, out)
    assert expected[er[3]] == pytest.approx(run.WALL_MARGIN * 500.0)  # the cell's median
    # a cell with no finished run is taken to be as slow as the slowest cell known
    assert expected[online[0]] == expected[online[1]] == expected[er[3]]


def test_until_takes_a_clock_time_or_an_iso_date_and_refuses_the_past() -> None:
    now = datetime(2026, 12, 25, 15, 0, tzinfo=UTC)
    assert run.parse_until("16:45", now) == datetime(2026, 12, 25, 16, 45, tzinfo=UTC)
    assert run.parse_until("9:30", now) == datetime(2026, 12, 26, 9, 30, tzinfo=UTC)  # tomorrow
    assert run.parse_until("2026-12-27T08:00", now) == datetime(2026, 12, 27, 8, tzinfo=UTC)
    for text, message in (("2026-12-24T08:00", "already past"), ("25:00", "expected HH:MM"),
                          ("soon", "expected HH:MM")):  # fmt: skip
        with pytest.raises(argparse.ArgumentTypeError, match=message):
            run.parse_until(text, now)


def test_the_first_run_that_fits_before_until_starts_next(tmp_path: Path) -> None:
    slow, fast, slower = run.benchmark_jobs(tmp_path, 3, ["dqn-er"])
    expected = {slow: 1000.0, fast: 100.0, slower: 2000.0}
    assert run.next_fitting([slow, fast, slower], expected, 0.0, None) is slow  # no deadline
    assert run.next_fitting([slow, fast, slower], expected, 0.0, 1500.0) is slow
    assert run.next_fitting([slow, fast, slower], expected, 0.0, 500.0) is fast
    assert run.next_fitting([slow, slower], expected, 0.0, 500.0) is None


def test_runs_not_expected_to_finish_by_until_are_not_started(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out, dest = tmp_path / "runs", tmp_path / "results"
    jobs = run.benchmark_jobs(out, 3, ["dqn-er"])
    _finish(jobs[0], 3600.0)  # an hour a run; the deadline is ten minutes away
    until = datetime.now().astimezone() + timedelta(minutes=10)
    assert run.run_uncollected(jobs, out, dest, 2, until) == 0
    assert capsys.readouterr().out.splitlines() == [
        "1 of 3 runs finished; 2 to run",
        f"2 runs left: none expected to finish by {until:%Y-%m-%d %H:%M %Z}",
    ]
    assert not jobs[1].run_dir.parent.joinpath(f"{jobs[1].run_dir.name}.toml").exists()
