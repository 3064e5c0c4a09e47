"""`trackshift up` never waits forever: a service that exits 0 before the run ended is restarted
like a crashed one (or fails the run), a run that stops moving is stopped by the watchdog, bad
counts are refused, and a run directory in use by another `up` or service is refused."""

from __future__ import annotations

import contextlib
import os
import re
import signal
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import pytest

from protocol.keys import Keys
from protocol.session import free_tcp_endpoint, open_session, publisher, zenoh_config
from services.common import statefile
from services.common.config_file import ConfigError
from services.common.runlock import RunLock, lock_path, probe
from tests.integration.conftest import ROOT
from trackshift.experiment import resolve_experiment
from trackshift.run import up
from trackshift.run.monitor import Monitor, Progress
from trackshift.run.rundir import check_clearable, clear_run_dir, document_differences
from trackshift.run.watchdog import Watchdog, stall_message

CONFIG = """
[experiment]
checkpoint_every = 400

[evaluator]
matrix = false
"""
ARGS = ("--preset", "qtable", "--seed", "2", "--train-steps", "3000", "--eval-steps", "300")


# -- refused before anything starts ---------------------------------------------------------
@pytest.mark.parametrize(
    ("flags", "message"),
    [
        (["--restarts", "-3"],
         "trackshift up: --restarts: a count in 0..1000 (0 = never restart), got -3"),
        (["--stall-timeout", "-1"],
         "trackshift up: --stall-timeout: seconds >= 0 (0 disables the watchdog), got -1"),
        (["--stall-timeout", "nan"],
         "trackshift up: --stall-timeout: seconds >= 0 (0 disables the watchdog), got nan"),
    ],
)  # fmt: skip
def test_negative_counts_are_refused(tmp_path: Path, capsys, flags, message) -> None:
    run_dir = tmp_path / "run"
    assert up.main(["--out", str(run_dir), *flags]) == 2
    assert capsys.readouterr().err.splitlines() == [message]
    assert not run_dir.exists()


def test_a_negative_stall_timeout_in_the_file_is_refused(tmp_path: Path, capsys) -> None:
    cfg = tmp_path / "exp.toml"
    cfg.write_text("[experiment]\nstall_timeout = -5\n")
    assert up.main(["--config", str(cfg), "--out", str(tmp_path / "run")]) == 2
    assert capsys.readouterr().err.splitlines() == [
        "trackshift up: [experiment].stall_timeout: seconds >= 0 (0 disables the watchdog), got -5"
    ]


def test_a_run_dir_in_use_by_another_up_is_refused(tmp_path: Path, capsys) -> None:
    run_dir = (tmp_path / "run").resolve()
    with RunLock(run_dir, "up"):
        assert up.main(["--out", str(run_dir), "--preset", "qtable"]) == 2
        err = capsys.readouterr().err.splitlines()
        assert err == [
            f"trackshift up: {run_dir} is in use by another trackshift up (pid {os.getpid()}); "
            "wait for it or choose another run directory"
        ]
        assert up.main(["--out", str(run_dir), "--fresh"]) == 2  # --fresh too: nothing cleared
    assert sorted(p.name for p in run_dir.iterdir()) == [".up.lock"]


@pytest.mark.parametrize("owner", ["learner", "simulator-3"])
@pytest.mark.parametrize("fresh", [[], ["--fresh"]])
def test_a_run_dir_with_a_service_started_by_hand_is_refused(
    tmp_path: Path, capsys, owner, fresh
) -> None:
    run_dir = (tmp_path / "run").resolve()
    (run_dir / "logs").mkdir(parents=True)
    (run_dir / "logs" / f"{owner}.log").write_text("its log")
    with RunLock(run_dir, owner):
        assert up.main(["--out", str(run_dir), "--preset", "qtable", *fresh]) == 2
    assert capsys.readouterr().err.splitlines()[-1] == (
        f"trackshift up: {run_dir} is in use by a trackshift {owner} (pid {os.getpid()}); "
        "wait for it or choose another run directory"
    )
    assert not (run_dir / "config.json").exists()  # nothing started, nothing written
    assert (run_dir / "logs" / f"{owner}.log").read_text() == "its log"  # nor cleared


def test_a_complete_run_is_shown_without_a_lock(tmp_path: Path, capsys) -> None:
    run_dir = (tmp_path / "run").resolve()
    run_dir.mkdir()
    (run_dir / "results.json").write_text("{}")
    with RunLock(run_dir, "up"), pytest.MonkeyPatch.context() as mp:
        mp.setattr("services.evaluator.results.results_table", lambda _doc: "the table")
        assert up.main(["--out", str(run_dir)]) == 0  # read only: another `up` is no bar
    assert "the table" in capsys.readouterr().out


def test_fresh_keeps_the_lock_files_and_counts_them_as_a_runs(tmp_path: Path) -> None:
    run_dir = tmp_path / "run"
    (run_dir / "state").mkdir(parents=True)
    (run_dir / "config.json").write_text("{}")
    for owner in ("learner", "simulator-1"):
        RunLock(run_dir, owner).acquire().release()  # left by processes long gone
    with RunLock(run_dir, "up"):
        check_clearable(run_dir)  # lock files are a run's own
        assert clear_run_dir(run_dir)
        assert sorted(p.name for p in run_dir.iterdir()) == [
            ".learner.lock",
            ".simulator-1.lock",
            ".up.lock",
        ]
        (run_dir / "thesis.tex").write_text("mine")
        with pytest.raises(ConfigError, match=r"thesis\.tex"):
            check_clearable(run_dir)
    assert lock_path(run_dir, "up").exists()


def test_the_stall_timeout_is_not_part_of_the_experiment() -> None:
    a = resolve_experiment({"experiment": {"run_id": "r", "stall_timeout": 60}})
    b = resolve_experiment({"experiment": {"run_id": "r"}})
    assert document_differences(a.document, b.document) == []


# -- the watchdog ---------------------------------------------------------------------------
class Clock:
    def __init__(self) -> None:
        self.t = 1000.0

    def __call__(self) -> float:
        return self.t


def test_the_watchdog_fires_only_when_nothing_moves() -> None:
    clock = Clock()
    dog = Watchdog(300.0, clock)
    dog.observe(("step", 0))
    for step in range(1, 100):  # a slow run: one sign of progress every 299 s
        clock.t += 299.0
        dog.observe(("step", step))
        assert not dog.stalled()
    clock.t += 299.0
    dog.observe(("step", 99))  # the same again is no progress
    assert not dog.stalled()
    clock.t += 1.0
    assert dog.stalled() and dog.idle_s() == 300.0
    off = Watchdog(0.0, clock)
    clock.t += 1e9
    assert not off.stalled()


def test_the_stall_message_says_what_stalled_where(tmp_path: Path) -> None:
    p = Progress(step=1234, subtask=0, subtask_count=4, evals=2, stats_at=100.0)
    assert stall_message(p, 3000, 300, tmp_path, now=401.0) == (
        "trackshift up: no progress for 300 s: training at step 1,234 of 3,000 (sub-task 1, last "
        f"learner stats 301 s ago), 2 of 4 evaluations done; stopped; see {tmp_path}/logs/"
    )
    p = Progress(step=0, subtask_count=3)
    assert "training at step 0 of 9,000 (sub-task 1, no learner stats yet), 0 of 3 " in (
        stall_message(p, 9000, 300, tmp_path, now=5.0)
    )
    p = Progress(step=9000, subtask=2, subtask_count=3, evals=1, training_done=True)
    assert stall_message(p, 9000, 12.5, tmp_path, now=5.0) == (
        "trackshift up: no progress for 12.5 s: training done (9,000 steps), evaluation stalled "
        f"with 1 of 3 evaluations done; stopped; see {tmp_path}/logs/"
    )


@pytest.mark.timeout(60)
def test_the_monitor_sees_evaluation_steps_but_not_a_resent_command() -> None:
    endpoint = free_tcp_endpoint()
    keys = Keys("watch")
    with open_session(zenoh_config(listen=[endpoint])) as evaluator:
        monitor = Monitor(keys.run_id, [endpoint])
        try:
            pub = publisher(evaluator, keys.cmd("eval-1"))
            progress = Progress()
            deadline = time.monotonic() + 30
            while progress.eval_moves == 0:  # until the subscription has reached the peer
                assert time.monotonic() < deadline
                pub.put(b"cmd for frame 0")
                time.sleep(0.05)
                monitor.drain(progress)
            first = progress.eval_moves
            for _ in range(20):
                pub.put(b"cmd for frame 0")  # re-sent: no step
            pub.put(b"cmd for frame 1")
            publisher(evaluator, keys.cmd("train")).put(b"a training command")  # not watched
            while progress.eval_moves == first:
                assert time.monotonic() < deadline
                time.sleep(0.05)
                monitor.drain(progress)
            time.sleep(0.5)
            monitor.drain(progress)
            assert progress.eval_moves == first + 1
        finally:
            monitor.close()


# -- supervised runs ------------------------------------------------------------------------
@pytest.fixture
def running(tmp_path: Path) -> Iterator[list[subprocess.Popen[str]]]:
    """Processes a test starts; killed at the end whatever happened."""
    procs: list[subprocess.Popen[str]] = []
    try:
        yield procs
    finally:
        for proc in procs:
            if proc.poll() is None:
                os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()


def start_up(tmp_path: Path, procs: list[subprocess.Popen[str]], *extra: str) -> Path:
    cfg = tmp_path / "exp.toml"
    cfg.write_text(CONFIG)
    run_dir = tmp_path / "run"
    procs.append(
        subprocess.Popen(
            [sys.executable, "-m", "trackshift", "up", "--config", str(cfg), *ARGS, "--out",
             str(run_dir), "--quiet", *extra],
            cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
            start_new_session=True,  # killpg in the fixture reaches its services too
        )
    )  # fmt: skip
    return run_dir


def learner_pid_after_checkpoint(run_dir: Path, proc: subprocess.Popen[str]) -> int:
    """The learner's pid once it has written its first checkpoint (it then resumes from it)."""
    deadline = time.monotonic() + 240
    while not (run_dir / statefile.LEARNER_FILE).exists():
        assert proc.poll() is None and time.monotonic() < deadline, "no learner checkpoint"
        time.sleep(0.1)
    log = (run_dir / "logs" / "learner.log").read_text()
    return int(re.findall(r" learner \[pid (\d+)\]", log)[-1])


@pytest.mark.slow
@pytest.mark.timeout(400)
def test_a_learner_stopped_by_sigterm_is_restarted_and_the_run_completes(
    tmp_path: Path, running: list[subprocess.Popen[str]]
) -> None:
    run_dir = start_up(tmp_path, running)
    proc = running[0]
    os.kill(learner_pid_after_checkpoint(run_dir, proc), signal.SIGTERM)  # a clean exit 0
    _out, err = proc.communicate(timeout=360)
    assert proc.returncode == 0, err[-3000:]
    assert (
        "trackshift up: the learner stopped (exit 0 before the run ended); restarting it (1/5)"
        in err
    )
    assert (run_dir / "results.json").is_file()
    assert "resumed" in (run_dir / "logs" / "learner.log").read_text()


@pytest.mark.slow
@pytest.mark.timeout(400)
def test_a_learner_exiting_early_without_restarts_fails_the_run(
    tmp_path: Path, running: list[subprocess.Popen[str]]
) -> None:
    run_dir = start_up(tmp_path, running, "--restarts", "0")
    proc = running[0]
    os.kill(learner_pid_after_checkpoint(run_dir, proc), signal.SIGTERM)
    _out, err = proc.communicate(timeout=120)
    assert proc.returncode == 1, err[-3000:]
    assert (
        f"trackshift up: the learner failed (exit 0 before the run ended); see "
        f"{run_dir.resolve() / 'logs' / 'learner.log'}" in err
    )
    assert "  | " in err  # the log's tail
    assert not (run_dir / "results.json").exists()


@pytest.mark.slow
@pytest.mark.timeout(400)
def test_a_stalled_run_is_stopped_with_where_it_stalled(
    tmp_path: Path, running: list[subprocess.Popen[str]]
) -> None:
    run_dir = start_up(tmp_path, running, "--stall-timeout", "20")
    proc = running[0]
    learner = learner_pid_after_checkpoint(run_dir, proc)
    os.kill(learner, signal.SIGSTOP)  # alive, holding its port, doing nothing
    try:
        _out, err = proc.communicate(timeout=300)
    finally:
        with contextlib.suppress(ProcessLookupError):
            os.kill(learner, signal.SIGCONT)
    assert proc.returncode == 1, err[-3000:]
    line = err.strip().splitlines()[-1]
    assert re.fullmatch(
        r"trackshift up: no progress for 20 s: training at step [\d,]+ of 9,000 \(sub-task \d, "
        rf"last learner stats \d+ s ago\), \d of 3 evaluations done; stopped; see "
        rf"{re.escape(str(run_dir.resolve() / 'logs'))}/",
        line,
    ), line
    assert not (run_dir / "results.json").exists()


@pytest.mark.slow
@pytest.mark.timeout(400)
def test_a_burst_of_signals_stops_up_once_and_frees_the_run_dir(
    tmp_path: Path, running: list[subprocess.Popen[str]]
) -> None:
    run_dir = start_up(tmp_path, running)
    proc = running[0]
    learner_pid_after_checkpoint(run_dir, proc)
    for sig in (signal.SIGTERM, signal.SIGINT, signal.SIGTERM, signal.SIGINT, signal.SIGTERM):
        proc.send_signal(sig)
    _out, err = proc.communicate(timeout=120)
    assert proc.returncode == 130, err[-3000:]
    assert "Traceback" not in err
    # every service stopped with it: no lock is held, the run directory is free to resume
    for owner in ("up", "simulator", "learner", "evaluator"):
        assert probe(run_dir.resolve(), owner) is None, owner
