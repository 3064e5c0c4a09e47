"""``trackshift sweep``: resume, failures, Ctrl-C (with a stand-in ``up``), and the real thing."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from dataclasses import replace
from pathlib import Path

import pytest

from tests.report.fakes import results_doc
from trackshift.run.sweep import Sweep, SweepConfig, main

FAKE_UP = Path(__file__).with_name("fake_up.py")
REPO = Path(__file__).resolve().parents[2]


def _fake(tmp_path: Path, *extra: str) -> tuple[str, ...]:
    template = tmp_path / "template.json"
    template.write_text(json.dumps(results_doc("x", 0, [1.0, 2.0, 3.0], [0.5, 0.5, 0.5])))
    return (sys.executable, str(FAKE_UP), str(template), *extra)


def _mtimes(out: Path) -> dict[str, int]:
    return {str(p.relative_to(out)): p.stat().st_mtime_ns for p in out.glob("*/seed*/results.json")}


@pytest.mark.timeout(120)
def test_failures_are_recorded_and_resume_skips_done_runs(tmp_path: Path) -> None:
    """Done runs are skipped, partial ones handed to `up` as they are (it resumes them), and
    with ``fresh`` partial ones are cleared first."""
    out = tmp_path / "sweep"
    stale = out / "qtable" / "seed2"
    stale.mkdir(parents=True)
    (stale / "leftover.txt").write_text("from a killed run")  # partial: no results.json
    cfg = SweepConfig(
        presets=("qtable", "broken"),
        seeds=(1, 2),
        out=out,
        jobs=2,
        train_steps=300,
        eval_steps=100,
        up_command=_fake(tmp_path),
        quiet=True,
    )
    assert Sweep(cfg, say=lambda _m: None).run() == 1
    state = json.loads((out / "sweep.json").read_text())
    by_cell = {(r["preset"], r["seed"]): r for r in state["runs"]}
    assert {k: r["status"] for k, r in by_cell.items()} == {
        ("qtable", 1): "done",
        ("qtable", 2): "done",
        ("broken", 1): "failed",
        ("broken", 2): "failed",
    }
    failed = by_cell[("broken", 1)]
    assert failed["exit_code"] == 3
    assert any("the learner failed" in line for line in failed["log_tail"])
    # the partial run was not cleared: `up` got its directory as it was, to resume it
    assert (stale / "leftover.txt").read_text() == "from a killed run"
    assert {k: r["resumed"] for k, r in by_cell.items()} == {
        ("qtable", 1): False,
        ("qtable", 2): True,
        ("broken", 1): False,
        ("broken", 2): False,
    }
    argv = json.loads((stale / "config.json").read_text())["argv"]
    assert argv[argv.index("--train-steps") + 1] == "300"
    assert argv[argv.index("--eval-steps") + 1] == "100"
    # the report holds the runs that finished and names the failed ones
    md = (out / "report" / "tables.md").read_text()
    assert "| qtable | 2 |" in md
    assert "broken/seed1`: partial run" in md
    before = _mtimes(out)
    assert len(before) == 2
    # again: the done runs are skipped untouched, the failed ones retried (and fail again)
    assert Sweep(cfg, say=lambda _m: None).run() == 1
    assert _mtimes(out) == before
    state = json.loads((out / "sweep.json").read_text())
    assert [r["status"] for r in state["runs"]] == ["skipped", "skipped", "failed", "failed"]
    assert [r["resumed"] for r in state["runs"]] == [False, False, True, True]
    # --fresh: the partial (failed) runs are cleared before `up` runs, as `up --fresh` clears
    # (a directory holding files a run does not write is left alone); done runs still skipped
    marker = out / "broken" / "seed1" / "state" / "leftover"
    marker.parent.mkdir()
    marker.write_text("from the failed run")
    foreign = out / "broken" / "seed2" / "notes.txt"
    foreign.write_text("not a run's")
    assert Sweep(replace(cfg, fresh=True), say=lambda _m: None).run() == 1
    assert not marker.exists()
    assert (out / "broken" / "seed1" / "config.json").is_file()  # then run again
    assert foreign.read_text() == "not a run's"
    assert _mtimes(out) == before
    state = json.loads((out / "sweep.json").read_text())
    assert state["fresh"] is True
    assert [r["status"] for r in state["runs"]] == ["skipped", "skipped", "failed", "failed"]
    assert [r["resumed"] for r in state["runs"]] == [False, False, False, False]
    assert state["runs"][3]["exit_code"] is None
    assert "holds files a run does not write (notes.txt)" in state["runs"][3]["reason"]
    assert "choose another --out" in state["runs"][3]["reason"]


@pytest.mark.timeout(120)
def test_ctrl_c_stops_every_child_cleanly(tmp_path: Path) -> None:
    out = tmp_path / "sweep"
    up = " ".join(_fake(tmp_path, "--sleep"))
    argv = [sys.executable, "-m", "trackshift", "sweep", "--presets", "a,b", "--seeds", "1"]
    argv += ["--jobs", "2", "--out", str(out), "--up-command", up, "--quiet"]
    proc = subprocess.Popen(argv, cwd=REPO, stderr=subprocess.PIPE)
    started = [out / p / "seed1" / "started" for p in ("a", "b")]
    deadline = time.monotonic() + 60
    while not all(f.exists() for f in started):
        assert proc.poll() is None, proc.stderr.read() if proc.stderr else ""
        assert time.monotonic() < deadline, "the children did not start"
        time.sleep(0.05)
    proc.send_signal(signal.SIGINT)
    assert proc.wait(60) == 130
    for f in started:
        pid = int(f.read_text())
        assert (f.parent / "got-sigint").read_text() == str(pid)  # it got SIGINT, not a kill
        with pytest.raises(ProcessLookupError):
            os.kill(pid, 0)
    state = json.loads((out / "sweep.json").read_text())
    assert state["interrupted"] is True
    assert [r["status"] for r in state["runs"]] == ["interrupted", "interrupted"]
    assert [r["exit_code"] for r in state["runs"]] == [130, 130]


def test_bad_options_exit_2(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["--presets", "nope", "--seeds", "1", "--out", str(tmp_path)]) == 2
    assert "presets: unknown ['nope']" in capsys.readouterr().err
    assert main(["--presets", "qtable", "--num-seeds", "0", "--out", str(tmp_path)]) == 2
    assert "num-seeds: an integer in 1..1000, got 0" in capsys.readouterr().err
    assert main(["--presets", "qtable", "--seeds", "1", "--jobs", "0", "--out", str(tmp_path)]) == 2
    assert "jobs: an integer in 1..256, got 0" in capsys.readouterr().err


@pytest.mark.slow
@pytest.mark.timeout(600)
def test_real_sweep_two_presets_two_seeds_then_resume(tmp_path: Path) -> None:
    """The real `trackshift up` (in process: one process a run), tiny budgets; the second call
    must not re-run anything."""
    out = tmp_path / "sweep"
    argv = [
        "--presets",
        "qtable,qtable-speedy",
        "--num-seeds",
        "2",
        "--jobs",
        "2",
        "--transport",
        "inproc",
    ]
    argv += ["--out", str(out), "--train-steps", "150", "--eval-steps", "50", "--quiet"]
    code = main(argv)
    state = json.loads((out / "sweep.json").read_text())
    assert code == 0, [(r["preset"], r["seed"], r["reason"], r["log_tail"]) for r in state["runs"]]
    assert [r["status"] for r in state["runs"]] == ["done"] * 4
    before = _mtimes(out)
    assert len(before) == 4
    for rel in before:
        doc = json.loads((out / rel).read_text())
        assert doc["preset"] == rel.split("/")[0]
    assert state["overrides"][-2:] == ["--transport", "inproc"]
    for rel in before:  # one process a run: the cores' log, no service logs
        logs = (out / rel).parent / "logs"
        assert sorted(p.name for p in logs.iterdir()) == ["inproc.log"]
    md = (out / "report" / "tables.md").read_text()
    assert "| qtable | 2 |" in md and "| qtable-speedy | 2 |" in md
    assert main(argv) == 0
    assert _mtimes(out) == before
    state = json.loads((out / "sweep.json").read_text())
    assert [r["status"] for r in state["runs"]] == ["skipped"] * 4


def test_ray_backend_without_ray_says_how_to_install_it(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setitem(sys.modules, "ray", None)  # importing it raises ImportError
    out = tmp_path / "s"
    argv = ["--presets", "qtable", "--seeds", "1", "--out", str(out), "--backend", "ray"]
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert "pip install 'trackshift[ray]'" in err and "Traceback" not in err
    assert not out.exists()


@pytest.mark.parametrize(
    ("extra", "expected"),
    [
        (["--address", "127.0.0.1:6379"], "--address: only with --backend ray"),
        (["--recordings"], "--recordings: only with --backend ray"),
        (["--max-retries", "-1"], "max-retries: an integer in 0..100"),
        (["--cpus-per-run", "0"], "cpus-per-run: a number in (0, 1024]"),
    ],
)
def test_ray_options_are_checked(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], extra: list[str], expected: str
) -> None:
    out = tmp_path / "s"
    assert main(["--presets", "qtable", "--seeds", "1", "--out", str(out), *extra]) == 2
    assert expected in capsys.readouterr().err
    assert not out.exists()


def test_a_tasks_files_are_written_results_last_and_kept_inside(tmp_path: Path) -> None:
    from trackshift.run import ray_backend

    work = tmp_path / "work"
    (work / "stats").mkdir(parents=True)
    (work / "checkpoints").mkdir()
    for rel in ("results.json", "config.json", "metrics.csv", "stats/learner.json"):
        (work / rel).write_text(rel)
    (work / "checkpoints" / "learner.safetensors").write_text("big")
    files, truncated = ray_backend.collect_files(work, recordings=False)
    assert not truncated
    assert sorted(files) == ["config.json", "metrics.csv", "results.json", "stats/learner.json"]
    written: list[str] = []
    real_write = ray_backend.atomic_write_bytes

    def spy(path: str | Path, data: bytes) -> None:
        written.append(Path(path).name)
        real_write(path, data)

    run_dir = tmp_path / "out" / "qtable" / "seed1"
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(ray_backend, "atomic_write_bytes", spy)
        ray_backend.write_files(run_dir, files)
    assert written[-1] == "results.json"
    assert (run_dir / "stats" / "learner.json").read_text() == "stats/learner.json"
    with pytest.raises(ValueError, match="outside its run directory"):
        ray_backend.write_files(run_dir, {"../../escape": b"x"})
    assert not (tmp_path / "out" / "escape").exists()
