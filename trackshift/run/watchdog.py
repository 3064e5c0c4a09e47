"""``up``'s stall watchdog: when the run last moved, by what the monitor heard and what the
services wrote, and what to say when it stopped moving."""

from __future__ import annotations

import contextlib
import os
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from trackshift.run.monitor import Progress
from trackshift.run.rundir import CHECKPOINTS, LOGS, SNAPSHOTS, STATE, TRACES

WATCHED = (STATE, TRACES, CHECKPOINTS, SNAPSHOTS)
"""Run-directory folders whose files change as a run moves: the simulator's checkpoints and
action log, the evaluator's state after each evaluation, traces, the learner's checkpoint and
snapshots."""


DISK_POLL_S = 2.0
"""How often the watchdog looks at the run directory."""


def disk_signature(run_dir: Path) -> tuple[tuple[int, int, int], ...]:
    """(files, newest mtime in ns, total size) of each folder in `WATCHED`: it changes
    whenever a service writes there."""
    out = []
    for name in WATCHED:
        count = newest = size = 0
        with contextlib.suppress(OSError), os.scandir(run_dir / name) as entries:
            for entry in entries:
                with contextlib.suppress(OSError):  # removed meanwhile
                    st = entry.stat()
                    count += 1
                    newest = max(newest, st.st_mtime_ns)
                    size += st.st_size
        out.append((count, newest, size))
    return tuple(out)


class Watchdog:
    """When the run last moved: any change of what it is shown resets the clock.

    :param timeout: seconds without a change after which the run counts as stalled (0: never).
    :param clock: the time source (``time.monotonic``).
    """

    def __init__(self, timeout: float, clock: Callable[[], float] = time.monotonic) -> None:
        self.timeout = timeout
        self.clock = clock
        self.moved_at = clock()
        self.seen: Any = None

    def observe(self, signature: Any) -> None:
        if signature != self.seen:
            self.seen = signature
            self.moved_at = self.clock()

    def idle_s(self) -> float:
        return self.clock() - self.moved_at

    def stalled(self) -> bool:
        return self.timeout > 0 and self.idle_s() >= self.timeout


def stall_message(
    progress: Progress, total_steps: int, timeout: float, run_dir: Path, now: float
) -> str:
    """What `up` says when its watchdog stops a run: which part stalled, where."""
    evals = f"{progress.evals} of {progress.subtask_count or '?'} evaluations done"
    if progress.training_done or (total_steps and progress.step >= total_steps):
        where = f"training done ({total_steps:,} steps), evaluation stalled with {evals}"
    else:
        stats = (
            "no learner stats yet"
            if progress.stats_at is None
            else f"last learner stats {now - progress.stats_at:.0f} s ago"
        )
        where = (
            f"training at step {progress.step:,} of {total_steps:,} (sub-task "
            f"{progress.subtask + 1}, {stats}), {evals}"
        )
    return f"trackshift up: no progress for {timeout:g} s: {where}; stopped; see {run_dir / LOGS}/"
