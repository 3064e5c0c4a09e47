"""The child processes that do a run's work: ``up``'s services and ``sweep``'s ``up`` runs.

Each runs in its own session with its output appended to a log file; it is asked to stop by a
signal and killed only when it outlives a grace period. Should its parent die, even by SIGKILL,
the kernel sends it SIGTERM (Linux), so that no child outlives the one supervising it.
"""

from __future__ import annotations

import contextlib
import os
import signal
import subprocess
import time
from dataclasses import dataclass
from pathlib import Path
from typing import IO


@dataclass
class Child:
    """One supervised process; :meth:`start` again after it stopped restarts it."""

    name: str
    argv: list[str]
    log_path: Path
    stop_signal: signal.Signals = signal.SIGTERM
    """How it is asked to stop cleanly."""
    proc: subprocess.Popen[bytes] | None = None
    log: IO[bytes] | None = None
    restarts: int = 0
    """Times the supervisor started it again."""

    def start(self, header: str = "") -> None:
        """Start it, its output appended to its log (after ``header``): a restarted or resumed
        one's log keeps the story of the attempts before."""
        self.log_path.parent.mkdir(parents=True, exist_ok=True)
        self.log = open(self.log_path, "ab")  # noqa: SIM115 (closed in wait())
        if header:
            self.log.write(header.encode())
            self.log.flush()
        # Its own session: a terminal's Ctrl-C reaches the supervisor only, which then stops
        # its children in order (a second SIGINT would cut their clean stop short).
        self.proc = subprocess.Popen(
            self.argv,
            stdout=self.log,
            stderr=subprocess.STDOUT,
            start_new_session=True,
            preexec_fn=_terminate_with_parent,
        )

    def poll(self) -> int | None:
        """Its exit code, None while it runs (or before it started)."""
        return None if self.proc is None else self.proc.poll()

    def ask_to_stop(self) -> None:
        """Send it its stop signal, if it still runs."""
        if self.proc is not None and self.proc.poll() is None:
            with contextlib.suppress(ProcessLookupError):
                self.proc.send_signal(self.stop_signal)
                # A suspended one (SIGSTOP, a stray Ctrl-Z) could act on it only when resumed.
                self.proc.send_signal(signal.SIGCONT)

    def wait(self, deadline: float) -> int | None:
        """Wait for it to exit until ``deadline`` (``time.monotonic``), then kill its process
        group; its log is closed. The exit code, None when it never started."""
        code = None
        if self.proc is not None:
            try:
                code = self.proc.wait(max(0.1, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                # Not reaped yet, so the pid (its session's group) is still its own.
                with contextlib.suppress(ProcessLookupError, PermissionError):
                    os.killpg(self.proc.pid, signal.SIGKILL)
                code = self.proc.wait()
        self.close_log()
        return code

    def stop(self, grace: float = 10.0) -> int | None:
        """Ask it to stop, and kill it when it has not after ``grace`` seconds."""
        self.ask_to_stop()
        return self.wait(time.monotonic() + grace)

    def close_log(self) -> None:
        if self.log is not None:
            self.log.close()
            self.log = None


def describe_exit(code: int | None) -> str:
    """An exit code as a user reads it: ``exit 1``, ``killed by SIGKILL``."""
    if code is not None and code < 0:
        try:
            return f"killed by {signal.Signals(-code).name}"
        except ValueError:
            return f"killed by signal {-code}"
    return f"exit {code}"


def _terminate_with_parent() -> None:
    """In the child before exec: SIGTERM when the parent dies (Linux prctl)."""
    import ctypes

    pr_set_pdeathsig = 1
    # Not Linux: the children then outlive a killed parent, as plain child processes do.
    with contextlib.suppress(OSError, AttributeError):
        ctypes.CDLL(None, use_errno=True).prctl(pr_set_pdeathsig, signal.SIGTERM)
