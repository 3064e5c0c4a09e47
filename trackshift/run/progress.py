"""``up``'s progress display and its closing summary.

On a terminal: two tqdm bars, the current phase (a sub-task's training steps, then the
evaluations) and the whole run (training and evaluation steps), each with its total and ETA.
Elsewhere (a log file, a pipe, CI): one plain line every :data:`PLAIN_PERIOD_S` seconds, no
control codes. Until the first training step there is one "starting services" line instead of
empty figures. Pure presentation: the runners hand it a :class:`Status`.
"""

from __future__ import annotations

import math
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import IO, Any

from services.common.schedule import plain
from trackshift.experiment import Experiment

PLAIN_PERIOD_S = 10.0
"""Seconds between the plain progress lines (stdout not a terminal)."""
STARTING = "starting services"


@dataclass(frozen=True)
class Status:
    """Where a run is, as a runner knows it."""

    step: int
    """Training steps learned from."""
    subtask: int
    """The sub-task trained (0-based)."""
    eval_steps: int
    """Evaluation steps run (every frozen policy's, learning-curve points too)."""
    evals: int = 0
    """Sub-tasks whose own policy's evaluation is done."""
    epsilon: float | None = None
    rate: float | None = None
    """Training steps per second, recently."""
    recent_return: float | None = None
    """Mean return of the latest training episodes."""
    started: bool = True
    """Training has begun (False: the services are still starting)."""
    training_done: bool = False


@dataclass(frozen=True)
class Totals:
    """What a run will do, from its experiment."""

    subtask_steps: tuple[int, ...]
    tracks: tuple[str, ...]
    eval_steps: int
    """Evaluation steps the run will run: the matrix (or each sub-task's own cell) and the
    learning curve's points."""

    @property
    def train_steps(self) -> int:
        return sum(self.subtask_steps)

    @property
    def steps(self) -> int:
        return self.train_steps + self.eval_steps

    def start_of(self, subtask: int) -> int:
        return sum(self.subtask_steps[:subtask])


def totals_of(exp: Experiment) -> Totals:
    """The training and evaluation steps of ``exp`` (as its evaluator plans them: a setting
    met again is evaluated once; a periodic snapshot every ``snapshot_period`` learner steps)."""
    subtasks = exp.sim.schedule.subtasks
    steps = tuple(t.steps for t in subtasks)
    settings: list[Any] = []
    for t in subtasks:
        setting = plain({"track": t.track, "overrides": dict(t.overrides)})
        if setting not in settings:
            settings.append(setting)
    ev = exp.evaluator
    n = len(subtasks)
    cells = (n + 1) * len(settings) if ev.matrix else n
    period = exp.learner.config.snapshot_period
    learned = sum(steps) * exp.sim.train_envs
    points = learned // period if period and ev.curve_steps else 0
    return Totals(steps, tuple(t.track for t in subtasks),
                  cells * ev.eval_steps + points * ev.curve_steps)  # fmt: skip


def _clock(seconds: float) -> str:
    if not math.isfinite(seconds) or seconds < 0:
        return "?"
    s = round(seconds)
    return f"{s // 3600}h{s % 3600 // 60:02d}m" if s >= 3600 else f"{s // 60}m{s % 60:02d}s"


class ProgressView:
    """The display of one run's progress (see the module).

    :param totals: what the run will do.
    :param stream: where it goes (stderr).
    :param tty: draw bars; None: when ``stream`` is a terminal.
    :param clock: seconds, for the plain lines' period and ETA.
    """

    def __init__(self, totals: Totals, stream: IO[str] | None = None, tty: bool | None = None,
                 clock: Callable[[], float] = time.monotonic) -> None:  # fmt: skip
        self.totals = totals
        self.stream = stream if stream is not None else sys.stderr
        self.tty = self.stream.isatty() if tty is None else tty
        self.clock = clock
        self._said_starting = False
        self._t0: float | None = None
        self._done0 = 0
        self._last_line = -math.inf
        self._bars: list[Any] = []
        self._phase = ""

    def update(self, status: Status) -> None:
        """Show ``status`` (a plain line only every :data:`PLAIN_PERIOD_S` seconds)."""
        if not status.started:
            if not self._said_starting:
                self._said_starting = True
                print(f"{STARTING} ...", file=self.stream, flush=True)
            return
        now = self.clock()
        done = min(status.step, self.totals.train_steps) + status.eval_steps
        if self._t0 is None:  # the ETA counts from here (a resumed run starts part-way)
            self._t0, self._done0 = now, done
        if self.tty:
            self._draw(status, done)
        elif now - self._last_line >= PLAIN_PERIOD_S:
            self._last_line = now
            print(self.line(status, now), file=self.stream, flush=True)

    def line(self, status: Status, now: float) -> str:
        """The plain progress line of ``status``."""
        t = self.totals
        done = min(status.step, t.train_steps) + status.eval_steps
        phase, n, total = self._phase_of(status)
        eta = _clock(self._eta(done, now))
        parts = [
            f"{phase}: {n:,}/{total:,} ({_percent(n, total)})",
            f"overall {_percent(done, t.steps)}, ETA {eta}",
        ]
        if status.epsilon is not None and not self._evaluating(status):
            parts.append(f"eps {status.epsilon:.3f}")
        if status.rate is not None and not self._evaluating(status):
            parts.append(f"{status.rate:.0f} steps/s")
        if status.recent_return is not None:
            parts.append(f"recent return {status.recent_return:.2f}")
        parts.append(f"evaluations {status.evals}/{len(t.subtask_steps)}")
        return ", ".join(parts)

    def close(self) -> None:
        for bar in self._bars:
            bar.close()
        self._bars = []

    # -- internals ----------------------------------------------------------------------------
    def _evaluating(self, status: Status) -> bool:
        return status.training_done or status.step >= self.totals.train_steps

    def _phase_of(self, status: Status) -> tuple[str, int, int]:
        """The current phase's label, steps done and total."""
        t = self.totals
        if self._evaluating(status):
            return "evaluation", min(status.eval_steps, t.eval_steps), t.eval_steps
        k = min(max(status.subtask, 0), len(t.subtask_steps) - 1)
        label = f"sub-task {k + 1}/{len(t.subtask_steps)} {t.tracks[k]}"
        within = min(max(status.step - t.start_of(k), 0), t.subtask_steps[k])
        return label, within, t.subtask_steps[k]

    def _eta(self, done: int, now: float) -> float:
        if self._t0 is None or done <= self._done0 or now <= self._t0:
            return math.inf
        speed = (done - self._done0) / (now - self._t0)
        return (self.totals.steps - done) / speed

    def _draw(self, status: Status, done: int) -> None:
        from tqdm import tqdm

        phase, n, total = self._phase_of(status)
        if not self._bars:
            # ``initial``: a resumed run's steps before this invocation do not count in its rate.
            self._bars = [
                tqdm(total=total, initial=n, desc=phase, file=self.stream, position=0,
                     unit="step", dynamic_ncols=True, leave=True),
                tqdm(total=self.totals.steps, initial=done, desc="overall", file=self.stream,
                     position=1, unit="step", dynamic_ncols=True, leave=True),
            ]  # fmt: skip
            self._phase = phase
        bar, whole = self._bars
        if phase != self._phase:  # a new phase: its own total, rate and ETA
            self._phase = phase
            bar.set_description(phase, refresh=False)
            bar.initial = 0  # reset() redraws the bar at 0 before ours is set
            bar.reset(total=total)
            bar.initial = bar.n = n
        figures = {"evals": f"{status.evals}/{len(self.totals.subtask_steps)}"}
        if status.epsilon is not None and not self._evaluating(status):
            figures["eps"] = f"{status.epsilon:.3f}"
        if status.recent_return is not None:
            figures["return"] = f"{status.recent_return:.2f}"
        bar.set_postfix(figures, refresh=False)
        for b, value in ((bar, n), (whole, done)):
            if value > b.n:
                b.update(value - b.n)  # through update: tqdm's rate follows it
            b.refresh()


def _percent(n: int, total: int) -> str:
    return f"{100 * n / total:.0f}%" if total else "100%"


def summary_lines(results: dict[str, Any], run_dir: Path) -> list[str]:
    """What ``up`` prints after the results table: forgetting and backward transfer (from
    ``results.json``'s ``transfer``, docs/METRICS.md) and the commands to run next."""
    lines = []
    transfer = results.get("transfer")
    subs = results.get("subtasks", [])
    if isinstance(transfer, dict) and transfer.get("forgetting") is not None:
        tracks = [f"S{s['index'] + 1} {s['track']}" for s in subs]
        pairs = zip(tracks, transfer["forgetting"], strict=False)
        each = [f"{name} {value:+.3f}" for name, value in pairs if value is not None]
        lines.append(f"forgetting (reward per step right after training minus at the end): "
                     f"{', '.join(each) or 'none (one sub-task)'}")  # fmt: skip
        mean, bwt = transfer.get("mean_forgetting"), transfer.get("backward_transfer")
        if mean is not None and bwt is not None:
            lines.append(f"mean forgetting {mean:+.3f}, backward transfer (BWT) {bwt:+.3f}, "
                         f"final average {transfer['final_average']:.3f}")  # fmt: skip
    else:
        lines.append("forgetting and BWT: not measured ([evaluator].matrix = false)")
    last = subs[-1]["track"] if subs else "straight"
    lines += [
        "next:",
        f"  trackshift report {run_dir}",
        f"  trackshift view {run_dir}",
        f"  trackshift play {run_dir} --track {last}",
    ]
    return lines


def mean(values: Sequence[float]) -> float | None:
    """The mean of ``values``; None for none."""
    return sum(values) / len(values) if values else None
