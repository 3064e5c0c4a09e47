"""The three services' cores wired by direct calls in one process: ``up --transport inproc``.

No Zenoh, no codec on the hot path, no threads: what a core emits goes into one FIFO, and each
message is handed to the cores that subscribe to its key, in the order emitted. Queries are
direct calls (the simulator's control requests, the learner's snapshots). The cores are the
ones the Zenoh nodes drive, so for the same seed and config the run learns and evaluates
exactly what the lockstep run over Zenoh does (``results.json`` equal but for its timing). Only
lockstep: the realtime clock needs the wall clock between services.

With ``evaluate=False`` the run is the simulator's and the learner's cores alone: training to
the schedule's end, no evaluator (no ``results.json``, no recording), for benchmarks and tools
that only train.
"""

from __future__ import annotations

import dataclasses
import logging
import sys
import time
from collections import deque
from collections.abc import Callable
from pathlib import Path

from protocol.codec import decode
from protocol.keys import TRAIN_ENV, Keys, is_eval_env_id
from protocol.messages import (
    Command,
    EnvControl,
    EnvControlReply,
    EvalResult,
    Frame,
    LearnerStats,
    Message,
    PolicyAnnounce,
    PolicySnapshot,
    RunDone,
    SubtaskEvent,
)
from services.evaluator.core import EvaluatorCore
from services.learner.core import LearnerCore
from services.simulator.core import SimulatorCore
from trackshift.experiment import Experiment
from trackshift.run.progress import Status, mean

STATS_PERIOD_S = 0.5
MAX_REFUSALS = 5
"""Evaluation envs the simulator core may refuse in a row before the run is given up: in one
process nothing is late or lost, so a refusal repeats."""
PROGRESS_PERIOD_S = 1.0

Watch = Callable[[Message], None]
"""Sees every message before the cores do; it must not change it (benchmarks time and tally
the stream with one)."""


class InProcessError(RuntimeError):
    """The run cannot go on: nothing is left to do and the run is not complete (its evaluation,
    or train only its schedule)."""


class _Peers:
    """The queries, answered by the other cores at once."""

    def __init__(self, run: InProcessRun) -> None:
        self.run = run

    def control(self, request: EnvControl) -> EnvControlReply | None:
        reply, after = self.run.simulator.on_control(request)
        self.run.queue.extend(after)
        return reply

    def snapshot(self, version: int) -> PolicySnapshot | None:
        payload = self.run.learner.snapshot(version)
        return None if payload is None else decode(payload, PolicySnapshot)


class InProcessRun:
    """One run's three cores in this process.

    :param exp: the resolved experiment.
    :param run_dir: the run directory (checkpoints, results, recordings as in a Zenoh run).
    :param checkpoint_every: training steps between the cores' checkpoints.
    :param log: the parent of the three services' loggers.
    :param clock: wall time for timing and the learner's periodic stats.
    :param evaluate: run the evaluator too; False: train only, ending with the schedule.
    :param watch: called with each message before it is routed (see :data:`Watch`).
    """

    def __init__(
        self,
        exp: Experiment,
        run_dir: Path | None,
        checkpoint_every: int,
        log: logging.Logger,
        clock: Callable[[], float] = time.perf_counter,
        *,
        evaluate: bool = True,
        watch: Watch | None = None,
    ) -> None:
        if exp.sim.realtime:
            raise ValueError("the in-process runner is lockstep only (realtime = false)")
        self.keys = Keys(exp.run_id)
        self.clock = clock
        self.watch = watch
        self.queue: deque[Message] = deque()
        peers = _Peers(self)
        emit = self.queue.append
        # One simulator core serves every training env (there are no shards to spread over).
        sim_settings = dataclasses.replace(exp.sim, sim_processes=1, shard=0)
        self.simulator = SimulatorCore(
            self.keys, sim_settings, run_dir, log.getChild("simulator"), emit, wait_for=()
        )
        self.learner = LearnerCore(
            self.keys, exp.learner, run_dir, log.getChild("learner"), emit, peers,
            checkpoint_every,
        )  # fmt: skip
        self.evaluator: EvaluatorCore | None = None
        """None in a train-only run."""
        if evaluate:
            self.evaluator = EvaluatorCore(
                self.keys, exp.evaluator, run_dir, log.getChild("evaluator"), emit, peers,
                clock=clock, checkpoint_every=checkpoint_every,
            )  # fmt: skip
        self.train_index = {env.env_id: i for i, env in enumerate(self.learner.envs)}
        self.results_path = ""
        self._t_stats = self._t_progress = 0.0
        self._steps_at_stats = 0

    def run(self, progress: Callable[[InProcessRun], None] | None = None) -> str:
        """Train and evaluate to the end; the path of ``results.json`` ("" without a run dir,
        or train only).

        :param progress: called about every :data:`PROGRESS_PERIOD_S` seconds.
        :raises DivergenceError: the learner's loss was not finite (its last checkpoint kept).
        :raises StateFileError: a checkpoint to resume from cannot be read.
        :raises InProcessError: the cores stopped short of the end.
        """
        sim, learner, evaluator = self.simulator, self.learner, self.evaluator
        sim.prepare()
        if evaluator is not None:
            evaluator.start()
        learner.start()
        # Presence as the liveliness tokens would tell it: the schedule starts once both are up.
        if evaluator is not None:
            learner.on_alive("evaluator", True)
        sim.on_alive("learner", True)
        if evaluator is not None:
            sim.on_alive("evaluator", True)
        self._t_stats = self._t_progress = self.clock()
        self._steps_at_stats = refusals = 0
        if evaluator is not None:  # a resumed run may have evaluations waiting
            evaluator.start_next()
        try:
            while True:
                self._drain(progress)
                if evaluator is None:
                    if self._schedule_done():
                        return self.results_path
                    raise InProcessError("nothing left to do and the schedule is not done (a "
                                         "core refused its input: see the log)")  # fmt: skip
                if evaluator.finished:
                    self.results_path = evaluator.finish()
                    while self.queue:  # the RunDone: the learner and simulator end too
                        self._route(self.queue.popleft())
                    return self.results_path
                retry_at = evaluator.start_next()
                if retry_at is None:
                    refusals = 0  # counted in a row
                    if not self.queue:
                        raise InProcessError(
                            "nothing left to do and the evaluation is not complete (a core "
                            "refused its input: see the log)"
                        )
                    continue
                # A refused env: the simulator core said why (log).
                refusals += 1
                if refusals > MAX_REFUSALS:
                    raise InProcessError(f"the simulator refused {refusals} evaluation "
                                         "envs in a row (see the log)")  # fmt: skip
                time.sleep(max(0.0, retry_at - self.clock()))
        finally:
            learner.close()
            sim.write_stats()
            if evaluator is not None:
                evaluator.close()

    def _drain(self, progress: Callable[[InProcessRun], None] | None) -> None:
        """Route the queued messages (and what they cause) until none is left; between them,
        start the next evaluation when none runs, emit the learner's stats and report progress."""
        learner, evaluator = self.learner, self.evaluator
        while self.queue:
            msg = self.queue.popleft()
            busy = evaluator is not None and evaluator.job is not None
            self._route(msg)
            # A new evaluation can only come with a policy or a setting, or once one ends.
            if (
                evaluator is not None
                and evaluator.job is None
                and (busy or isinstance(msg, (PolicyAnnounce, SubtaskEvent)))
            ):
                evaluator.start_next()
            now = self.clock()
            if evaluator is not None and now - self._t_stats >= STATS_PERIOD_S:
                # Only the evaluator subscribes to them (its recording).
                rate = (learner.step - self._steps_at_stats) / (now - self._t_stats)
                self.queue.append(learner.stats(rate))
                self._t_stats, self._steps_at_stats = now, learner.step
            if progress is not None and now - self._t_progress >= PROGRESS_PERIOD_S:
                progress(self)
                self._t_progress = now

    def _schedule_done(self) -> bool:
        """Every training env has run its schedule and the learner has learned from it all."""
        sim = self.simulator
        runners = [sim.envs.get(env) for env in sim.own_train_ids()]
        return all(r is not None and r.done for r in runners) and not self.learner.mid_step

    def _route(self, msg: Message) -> None:
        """Hand a message to the cores subscribed to its key (train only: what only the
        evaluator subscribes to is dropped)."""
        if self.watch is not None:
            self.watch(msg)
        evaluator = self.evaluator
        if isinstance(msg, Frame):
            index = self.train_index.get(msg.env)
            if index is not None:
                self.learner.on_frame(index, msg)
                if evaluator is not None:
                    evaluator.on_frame(msg.env, msg)
            elif evaluator is not None and is_eval_env_id(msg.env):
                evaluator.on_frame(msg.env, msg)
        elif isinstance(msg, Command):
            self.simulator.on_command(msg.env, msg)
        elif isinstance(msg, SubtaskEvent):
            # The evaluator follows the first training env's schedule.
            if evaluator is not None and msg.env == TRAIN_ENV:
                evaluator.on_subtask_event(msg)
        elif isinstance(msg, PolicyAnnounce):
            if evaluator is not None:
                evaluator.on_announce(msg)
        elif isinstance(msg, LearnerStats):
            if evaluator is not None:
                evaluator.on_stats(msg)
        elif isinstance(msg, RunDone):
            self.learner.on_done(msg)
            self.simulator.on_done(msg)
        elif not isinstance(msg, EvalResult):  # results have no subscriber in the run itself
            raise TypeError(f"no route for {type(msg).__name__}")


def status_of(run: InProcessRun, rate: float | None = None) -> Status:
    """Where an in-process run is, for the progress display.

    :param rate: training steps per second, as the caller measured (None: not yet).
    """
    learner, evaluator = run.learner, run.evaluator
    eval_steps = evals = 0
    if evaluator is not None:
        job = evaluator.job
        eval_steps = evaluator.eval_steps_done + (0 if job is None else job.stats.steps)
        evals = sum(evaluator.plan.own(r, c) for r, c in evaluator.plan.done)
    return Status(
        step=learner.step // len(learner.envs),
        subtask=max(learner.subtask, 0),
        eval_steps=eval_steps,
        evals=evals,
        epsilon=float(learner.agent.epsilon),
        rate=rate,
        recent_return=mean(list(learner.recent_returns)),
        training_done=evaluator is not None and evaluator.schedule_done,
    )


def run_in_process(
    exp: Experiment,
    run_dir: Path,
    checkpoint_every: int,
    say: Callable[[str], None],
    log_file: Path,
    show: Callable[[Status], None] | None = None,
) -> int:
    """``trackshift up --transport inproc``: the run in this process, its log in ``log_file``;
    the exit code (0 done, 1 failed, 2 a state file refused, 130 interrupted).

    :param say: where its messages go.
    :param show: the progress display, called about every :data:`PROGRESS_PERIOD_S` seconds.
    """
    from services.common.statefile import StateFileError
    from services.learner.errors import DivergenceError

    log_file.parent.mkdir(parents=True, exist_ok=True)
    handler = logging.FileHandler(log_file)
    handler.setFormatter(logging.Formatter("%(asctime)s %(levelname)s %(name)s: %(message)s"))
    log = logging.getLogger("trackshift.inproc")
    log.setLevel(logging.INFO)
    log.addHandler(handler)
    log.propagate = False
    last = {"at": time.monotonic(), "step": -1}

    def progress(run: InProcessRun) -> None:
        if show is None:
            return
        now = time.monotonic()
        step = run.learner.step
        rate = None if last["step"] < 0 else (step - last["step"]) / max(now - last["at"], 1e-9)
        last["at"], last["step"] = now, step
        show(status_of(run, rate))

    try:
        run = InProcessRun(exp, run_dir, checkpoint_every, log)
        run.run(progress)
        return 0
    except KeyboardInterrupt:
        say("interrupted: the cores' checkpoints are written; `up` again resumes the run")
        return 130
    except StateFileError as exc:
        print(f"trackshift up: {exc}", file=sys.stderr)
        return 2
    except (DivergenceError, InProcessError) as exc:
        log.error("run stopped: %s", exc)
        print(f"trackshift up: the run stopped: {exc}; see {log_file}", file=sys.stderr)
        return 1
    finally:
        log.removeHandler(handler)
        handler.close()
