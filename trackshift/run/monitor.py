"""``up``'s own Zenoh session: what the services say about the run's progress, for the progress
display and the stall watchdog. It only listens: a message it cannot decode is skipped (the
services count rejections)."""

from __future__ import annotations

import queue
import time
from dataclasses import dataclass, field
from typing import Any

from protocol.keys import TRAIN_ENV, Keys
from trackshift.run.progress import Status, mean


@dataclass
class Progress:
    """What the monitor has heard, for the progress display and the stall watchdog."""

    step: int = 0
    subtask: int = 0
    epsilon: float = 1.0
    rate: float = 0.0
    returns: list[float] = field(default_factory=list)
    subtask_count: int = 0
    track: str = ""
    evals: int = 0
    done: bool = False
    training_done: bool = False
    """The simulator said the schedule is done (its ``schedule_done`` event)."""
    stats_at: float | None = None
    """When (``time.monotonic``) the learner's last stats arrived; None before any."""
    eval_moves: int = 0
    """Evaluation commands seen that differ from the one before (a re-sent one is no step):
    the evaluation steps run."""

    def status(self, train_envs: int = 1) -> Status:
        """What the progress display shows (the learner counts every training env's steps)."""
        return Status(
            step=self.step // max(train_envs, 1),
            subtask=self.subtask,
            eval_steps=self.eval_moves,
            evals=self.evals,
            epsilon=self.epsilon,
            rate=self.rate,
            recent_return=mean(self.returns),
            # The first stats come before the first step (the schedule waits for every
            # service): the run has started once it has moved.
            started=self.step > 0 or self.eval_moves > 0 or self.training_done,
            training_done=self.training_done,
        )

    def signature(self) -> tuple[Any, ...]:
        """Everything that changes when the run moves (the watchdog compares these)."""
        return (self.step, self.subtask, self.evals, self.done, self.training_done,
                self.eval_moves)  # fmt: skip


class Monitor:
    """A Zenoh session of `up`'s own, listening to stats, events and results."""

    def __init__(self, run_id: str, connect: list[str]) -> None:
        from protocol.session import open_session, zenoh_config

        self.keys = Keys(run_id)
        self.inbox: queue.Queue[tuple[str, bytes]] = queue.Queue()
        self.session = open_session(zenoh_config(connect=connect), retries=20)
        k = self.keys
        self._last_eval_cmd = b""
        self._eval_moves = 0

        def push(kind: str) -> Any:
            return lambda s: self.inbox.put((kind, s.payload.to_bytes()))

        def eval_cmd(sample: Any) -> None:
            # One per evaluation step: only compared, never queued or decoded. The evaluation
            # after training can run for long with nothing else to show that it moves.
            payload = sample.payload.to_bytes()
            if payload != self._last_eval_cmd:
                self._last_eval_cmd = payload
                self._eval_moves += 1

        self.subs = [
            self.session.declare_subscriber(k.stats(), push("stats")),
            self.session.declare_subscriber(k.subtask(TRAIN_ENV), push("subtask")),
            self.session.declare_subscriber(k.any_eval_result(), push("result")),
            self.session.declare_subscriber(k.eval_done(), push("done")),
            self.session.declare_subscriber(f"{k.root}/sim/eval-$*/cmd", eval_cmd),
        ]

    def drain(self, progress: Progress) -> None:
        from protocol.codec import decode
        from protocol.errors import ProtocolError
        from protocol.messages import EvalResult, LearnerStats, RunDone, SubtaskEvent

        progress.eval_moves = self._eval_moves
        while True:
            try:
                kind, payload = self.inbox.get_nowait()
            except queue.Empty:
                return
            try:
                if kind == "stats":
                    s = decode(payload, LearnerStats)
                    progress.step, progress.subtask = s.step, s.subtask
                    progress.epsilon, progress.rate = s.epsilon, s.steps_per_s
                    progress.returns = list(s.recent_returns)
                    progress.stats_at = time.monotonic()
                elif kind == "subtask":
                    e = decode(payload, SubtaskEvent)
                    progress.subtask_count = e.count
                    if e.kind == "start":
                        progress.subtask, progress.track = e.index, e.track
                    elif e.kind == "schedule_done":
                        progress.training_done = True
                elif kind == "result":
                    decode(payload, EvalResult)
                    progress.evals += 1
                elif kind == "done":
                    decode(payload, RunDone)
                    progress.done = True
            except ProtocolError:
                continue  # the services count rejections; the monitor only shows progress

    def close(self) -> None:
        for s in self.subs:
            s.undeclare()
        self.session.close()
