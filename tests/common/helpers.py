"""A lone service process for the lock and signal tests: the learner of a tiny qtable run,
listening on a free loopback port (no peers: it waits for the simulator until stopped)."""

from __future__ import annotations

import subprocess
import sys
import time
from pathlib import Path

from protocol.session import free_tcp_endpoint

ROOT = Path(__file__).resolve().parents[2]
CONFIG = '[experiment]\nrun_id = "lock-test"\npreset = "qtable"\ntrain_steps = 100\n'


def start_learner(tmp_path: Path, run_dir: Path, name: str) -> tuple[subprocess.Popen[bytes], Path]:
    """``trackshift learner`` on ``run_dir``, its output in ``tmp_path/<name>.log``."""
    cfg = tmp_path / "exp.toml"
    cfg.write_text(CONFIG)
    log = tmp_path / f"{name}.log"
    argv = [sys.executable, "-m", "trackshift", "learner", "--config", str(cfg), "--run-dir",
            str(run_dir), "--listen", free_tcp_endpoint()]  # fmt: skip
    with open(log, "wb") as out:
        proc = subprocess.Popen(argv, cwd=ROOT, stdout=out, stderr=subprocess.STDOUT)
    return proc, log


def wait_for_line(proc: subprocess.Popen[bytes], log: Path, text: str, seconds: float) -> None:
    """Until ``text`` is in the log (a liveness guard: the test's timeout is the real bound)."""
    deadline = time.monotonic() + seconds
    while text not in log.read_text(errors="replace"):
        assert proc.poll() is None, f"exited {proc.returncode}:\n{log.read_text()[-3000:]}"
        assert time.monotonic() < deadline, f"no {text!r} in:\n{log.read_text()[-3000:]}"
        time.sleep(0.1)


def kill(proc: subprocess.Popen[bytes]) -> None:
    if proc.poll() is None:
        proc.kill()
    proc.wait()
