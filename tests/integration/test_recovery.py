"""Crash recovery: services killed with SIGKILL mid-run; the run ends as an uninterrupted one."""

from __future__ import annotations

import os
import random
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from tests.integration.conftest import ROOT, history_figures, load_results, run_cli

pytestmark = [pytest.mark.slow, pytest.mark.timeout(600)]

CONFIG = """
[experiment]
checkpoint_every = 400

[evaluator]
matrix = false
"""
ARGS = ("--preset", "qtable", "--seed", "4", "--train-steps", "3000", "--eval-steps", "300")


def latest_pid(log: Path, service: str) -> int | None:
    try:
        pids = re.findall(rf" {service} \[pid (\d+)\]", log.read_text())
    except OSError:
        return None
    return int(pids[-1]) if pids else None


def training_step(log: Path) -> int:
    """The last sub-task event's step in the simulator's log (progress that is on disk)."""
    try:
        steps = re.findall(r"sub-task \d+ \w+ \(\w+\) at step (\d+)", log.read_text())
    except OSError:
        return 0
    return int(steps[-1]) if steps else 0


@pytest.mark.parametrize("victims", [("learner", "simulator", "evaluator", "simulator")])
def test_sigkilled_services_resume_and_results_equal_a_clean_run(tmp_path, victims) -> None:
    cfg = tmp_path / "exp.toml"
    cfg.write_text(CONFIG)
    # The reference in process: the same cores as over Zenoh (tests/integration/test_transports.py).
    clean = run_cli("up", "--config", str(cfg), *ARGS, "--out", str(tmp_path / "clean"),
                    "--quiet", "--transport", "inproc")  # fmt: skip
    assert clean.returncode == 0, clean.stderr[-3000:]

    run_dir = tmp_path / "faulty"
    up = subprocess.Popen(
        [sys.executable, "-m", "trackshift", "up", "--config", str(cfg), *ARGS, "--out",
         str(run_dir), "--restarts", "10"],
        cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )  # fmt: skip
    rng = random.Random(int(os.environ.get("TRACKSHIFT_FAULT_SEED", "0")))
    killed = []
    try:
        sim_log = run_dir / "logs" / "simulator.log"
        deadline = time.monotonic() + 300
        # Wait until training runs (the first sub-task started), then kill at random moments.
        while training_step(sim_log) == 0 and "sub-task 0 start" not in _read(sim_log):
            assert time.monotonic() < deadline and up.poll() is None, "the run never started"
            time.sleep(0.1)
        for victim in victims:
            time.sleep(rng.uniform(0.5, 2.0))
            if up.poll() is not None or (run_dir / "results.json").exists():
                break
            pid = latest_pid(run_dir / "logs" / f"{victim}.log", victim)
            if pid is None:
                continue
            try:
                os.kill(pid, signal.SIGKILL)
                killed.append(victim)
            except ProcessLookupError:
                pass
            # Let the restarted one come back before the next kill.
            time.sleep(2.5)
        _out, err = up.communicate(timeout=400)
    finally:
        if up.poll() is None:
            up.kill()
            up.wait()
    assert up.returncode == 0, err[-4000:]
    assert len(killed) >= 2, f"the run ended before the kills: {killed}"
    assert err.count("restarting it") >= len(killed)
    logs = "".join(_read(run_dir / "logs" / f"{n}.log") for n in set(killed))
    assert "resumed" in logs  # a restarted service picked up its checkpoint, not a fresh start
    a, b = load_results(tmp_path / "clean"), load_results(run_dir)
    assert history_figures(a) == history_figures(b)
    assert [s["last_policy"] for s in a["subtasks"]] == [s["last_policy"] for s in b["subtasks"]]


def _read(path: Path) -> str:
    try:
        return path.read_text()
    except OSError:
        return ""
