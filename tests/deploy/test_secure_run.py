"""Whole (tiny) experiments through the secured router: the real simulator, learner and
evaluator processes, each with its shipped <service>-secure.json5, finish the run under the
access control, so the ACL allows everything the services really do, crash recovery included."""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import pytest

from services.common import statefile
from tests.deploy.helpers import REPO
from tests.deploy.secure import SERVICES, SecureRouter


def _service(
    secure_router: SecureRouter, tmp_path: Path, name: str, experiment: Path, run_dir: Path
) -> subprocess.Popen[str]:
    """``trackshift <name>`` on ``run_dir`` as a client of the secured router; its output goes
    to ``tmp_path/<name>.out`` (appended: a restart adds to it)."""
    client = tmp_path / f"{name}.json5"
    client.write_text(secure_router.client_text(name))
    client.chmod(0o600)
    with open(tmp_path / f"{name}.out", "a") as out:
        return subprocess.Popen(
            [sys.executable, "-m", "trackshift", name, "--config", str(experiment), "--run-dir",
             str(run_dir), "--zenoh-config", str(client)],
            cwd=REPO, stdout=out, stderr=subprocess.STDOUT, text=True,
        )  # fmt: skip


def _stop_all(procs: list[subprocess.Popen[str]]) -> None:
    for proc in procs:
        if proc.poll() is None:
            proc.kill()
        proc.wait()


def _output(tmp_path: Path, name: str) -> str:
    return (tmp_path / f"{name}.out").read_text(errors="replace")


@pytest.mark.slow
@pytest.mark.timeout(300)
def test_a_run_completes_through_the_secured_router(
    secure_router: SecureRouter, tmp_path: Path
) -> None:
    pytest.importorskip("services.common.runtime")
    experiment = tmp_path / "exp.toml"
    experiment.write_text(
        '[experiment]\nrun_id = "secure-run"\npreset = "qtable"\nseed = 1\n'
        "train_steps = 200\neval_steps = 50\n"
    )
    run_dir = tmp_path / "run"
    procs: dict[str, subprocess.Popen[str]] = {}
    try:
        for name in SERVICES:
            procs[name] = _service(secure_router, tmp_path, name, experiment, run_dir)
        codes = {name: proc.wait(timeout=240) for name, proc in procs.items()}
    finally:
        _stop_all(list(procs.values()))
    for name, code in codes.items():
        assert code == 0, f"{name} exited {code}:\n{_output(tmp_path, name)[-3000:]}"
    results = json.loads((run_dir / "results.json").read_text())
    assert results["run_id"] == "secure-run"
    # nothing a service sent was refused by another as malformed
    for name in SERVICES:
        stats = json.loads((run_dir / "stats" / f"{name}.json").read_text())
        assert stats["rejected"] == {}, (name, stats)


CRASH_EXPERIMENT = """
[experiment]
run_id = "secure-crash"
preset = "qtable"
seed = 3
train_steps = 800
eval_steps = 50
checkpoint_every = 100

[evaluator]
matrix = false
"""


def _without_timing(results: dict[str, Any]) -> dict[str, Any]:
    return {k: v for k, v in results.items() if k not in ("timing", "run_id")}


@pytest.mark.slow
@pytest.mark.timeout(420)
def test_a_learner_killed_in_a_secured_run_resumes_to_the_uninterrupted_results(
    secure_router: SecureRouter, tmp_path: Path
) -> None:
    experiment = tmp_path / "exp.toml"
    experiment.write_text(CRASH_EXPERIMENT)
    run_dir = tmp_path / "run"
    procs: dict[str, subprocess.Popen[str]] = {}
    restarted: list[subprocess.Popen[str]] = []
    try:
        for name in SERVICES:
            procs[name] = _service(secure_router, tmp_path, name, experiment, run_dir)
        checkpoint = run_dir / statefile.LEARNER_FILE
        actions = run_dir / "state" / "sim-actions.log"
        deadline = time.monotonic() + 240  # a liveness guard; the test's timeout bounds it too

        def wait_for(ready: Any) -> None:
            while not ready():
                assert all(p.poll() is None for p in procs.values()), "a service exited early"
                assert time.monotonic() < deadline, _output(tmp_path, "learner")[-3000:]
                time.sleep(0.02)

        wait_for(checkpoint.exists)
        # Some steps past the checkpoint (9 bytes per logged action), so the restarted learner
        # lacks frames the simulator has already sent: it must ask for a replay.
        logged = actions.stat().st_size
        wait_for(lambda: actions.stat().st_size >= logged + 9 * 30)
        procs["learner"].send_signal(signal.SIGKILL)
        procs["learner"].wait(30)
        assert not (run_dir / "results.json").exists(), "the run ended before the kill"
        # The same command again, as an operator or a supervisor would.
        restarted.append(_service(secure_router, tmp_path, "learner", experiment, run_dir))
        others = [procs["simulator"], procs["evaluator"], restarted[0]]
        codes = [proc.wait(timeout=300) for proc in others]
    finally:
        _stop_all([*procs.values(), *restarted])
    for name, code in zip(("simulator", "evaluator", "learner"), codes, strict=True):
        assert code == 0, f"{name} exited {code}:\n{_output(tmp_path, name)[-3000:]}"
    learner_out = _output(tmp_path, "learner")
    assert "resumed from the checkpoint at step" in learner_out
    assert "cannot replay" not in learner_out
    assert "replaying" in _output(tmp_path, "simulator")  # the learner's replay query arrived
    interrupted = json.loads((run_dir / "results.json").read_text())

    clean = subprocess.run(
        [sys.executable, "-m", "trackshift", "up", "--config", str(experiment), "--out",
         str(tmp_path / "clean"), "--quiet"],
        cwd=REPO, capture_output=True, text=True, timeout=300,
    )  # fmt: skip
    assert clean.returncode == 0, clean.stderr[-3000:]
    uninterrupted = json.loads((tmp_path / "clean" / "results.json").read_text())
    assert _without_timing(interrupted) == _without_timing(uninterrupted)
