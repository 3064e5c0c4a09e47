"""The run-directory locks: one holder per owner, a second refused at once with who holds it,
and a lock left by a dead process taken over."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
from pathlib import Path

import pytest

from services.common.runlock import RunDirInUse, RunLock, is_lock_file, lock_path, probe
from tests.common.helpers import ROOT, kill, start_learner, wait_for_line


def test_a_second_holder_is_refused_naming_the_first(tmp_path: Path) -> None:
    run_dir = tmp_path / "runs" / "x"
    with RunLock(run_dir, "up") as first:
        record = json.loads(first.path.read_text())
        assert record["pid"] == os.getpid() and record["owner"] == "up"
        with pytest.raises(RunDirInUse) as refused:
            RunLock(run_dir, "up").acquire()
        assert str(refused.value) == (
            f"{run_dir} is in use by another trackshift up (pid {os.getpid()}); wait for it or "
            "choose another run directory"
        )
        # other owners have locks of their own
        with RunLock(run_dir, "learner"), RunLock(run_dir, "simulator-1"):
            busy = probe(run_dir, "learner")
            assert busy is not None and "in use by a trackshift learner (pid" in str(busy)
        assert probe(run_dir, "learner") is None
    # released: taken again, and the file stays
    RunLock(run_dir, "up").acquire().release()
    assert lock_path(run_dir, "up").is_file()


def test_probe_creates_nothing(tmp_path: Path) -> None:
    assert probe(tmp_path / "absent", "learner") is None
    assert not (tmp_path / "absent").exists()


def test_lock_file_names() -> None:
    for name in (".up.lock", ".simulator.lock", ".simulator-3.lock", ".learner.lock",
                 ".evaluator.lock"):  # fmt: skip
        assert is_lock_file(name), name
    for name in ("up.lock", ".thesis.lock", ".simulator-x.lock", ".learner.lock.bak"):
        assert not is_lock_file(name), name


@pytest.mark.timeout(60)
def test_a_lock_left_by_a_killed_process_does_not_block(tmp_path: Path) -> None:
    run_dir = tmp_path / "run"
    holder = subprocess.Popen(
        [sys.executable, "-c", "import sys, time; from pathlib import Path; "
         "from services.common.runlock import RunLock; "
         "RunLock(Path(sys.argv[1]), 'up').acquire(); print('locked', flush=True); "
         "time.sleep(600)", str(run_dir)],
        cwd=ROOT, stdout=subprocess.PIPE, text=True,
    )  # fmt: skip
    try:
        assert holder.stdout is not None and holder.stdout.readline() == "locked\n"
        with pytest.raises(RunDirInUse, match=f"pid {holder.pid}"):
            RunLock(run_dir, "up").acquire()
        holder.send_signal(signal.SIGKILL)
        holder.wait(30)
    finally:
        if holder.poll() is None:
            holder.kill()
        holder.wait()
    assert json.loads(lock_path(run_dir, "up").read_text())["pid"] == holder.pid  # stale file
    with RunLock(run_dir, "up"):
        assert json.loads(lock_path(run_dir, "up").read_text())["pid"] == os.getpid()


@pytest.mark.slow
@pytest.mark.timeout(180)
def test_a_second_service_on_a_run_dir_is_refused_until_the_first_dies(tmp_path: Path) -> None:
    run_dir = tmp_path / "run"
    first, first_log = start_learner(tmp_path, run_dir, "first")
    procs = [first]
    try:
        wait_for_line(first, first_log, "learner up", 90)
        second, second_log = start_learner(tmp_path, run_dir, "second")
        procs.append(second)
        assert second.wait(60) == 2
        assert second_log.read_text().strip().splitlines()[-1] == (
            f"trackshift learner: {run_dir} is in use by another trackshift learner "
            f"(pid {first.pid}); wait for it or choose another run directory"
        )
        first.send_signal(signal.SIGKILL)
        first.wait(30)
        third, third_log = start_learner(tmp_path, run_dir, "third")
        procs.append(third)
        wait_for_line(third, third_log, "learner up", 90)  # the dead one's lock blocks nobody
    finally:
        for proc in procs:
            kill(proc)
