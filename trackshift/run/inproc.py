"""The three services' cores wired by direct calls in one process: ``up --transport inproc``.

No Zenoh, no codec on the hot path, no threads: what a core emits goes into one FIFO, and each
message is handed to the cores that subscribe to its key, in the order emitted. Queries are
direct calls (the simulator's control requests, the learner's snapshots). The cores are the
ones the Zenoh nodes drive, so for the same seed and config the run learns and evaluates
exactly what the lockstep run over Zenoh does (``results.json`` equal but for its timing). Only
lockstep: the realtime clock needs the wall clock between services.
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

STATS_PERIOD_S = 0.5
MAX_REFUSALS = 5
"""Evaluation envs the simulator core may refuse in a row before the run is given up: in one
process nothing is late or lost, so a refusal repeats."""
PROGRESS_PERIOD_S = 1.0


class InProcessError(RuntimeError):
    """The run cannot go on: nothing is left to do and the evaluation is not complete."""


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
    """

    def __init__(
        self,
        exp: Experiment,
        run_dir: Path | None,
        checkpoint_every: int,
        log: logging.Logger,
        clock: Callable[[], float] = time.perf_counter,
    ) -> None:
        if exp.sim.realtime:
            raise ValueError("the in-process runner is lockstep only (realtime = false)")
        self.keys = Keys(exp.run_id)
        self.clock = clock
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
        self.evaluator = EvaluatorCore(
            self.keys, exp.evaluator, run_dir, log.getChild("evaluator"), emit, peers,
            clock=clock, checkpoint_every=checkpoint_every,
        )  # fmt: skip
        self.train_index = {env.env_id: i for i, env in enumerate(self.learner.envs)}
        self.results_path = ""

    def run(self, progress: Callable[[InProcessRun], None] | None = None) -> str:
        """Train and evaluate to the end; the path of ``results.json`` ("" without a run dir).

        :raises DivergenceError: the learner's loss was not finite (its last checkpoint kept).
        :raises StateFileError: a checkpoint to resume from cannot be read.
        :raises InProcessError: the cores stopped short of the end.
        """
        sim, learner, evaluator = self.simulator, self.learner, self.evaluator
        sim.prepare()
        evaluator.start()
        learner.start()
        # Presence as the liveliness tokens would tell it: the schedule starts once both are up.
        learner.on_alive("evaluator", True)
        sim.on_alive("learner", True)
        sim.on_alive("evaluator", True)
        t_stats = t_progress = self.clock()
        steps_at_stats = refusals = 0
        try:
            while True:
                while self.queue:
                    self._route(self.queue.popleft())
                    if evaluator.job is None:
                        evaluator.start_next()
                    now = self.clock()
                    if now - t_stats >= STATS_PERIOD_S:
                        rate = (learner.step - steps_at_stats) / (now - t_stats)
                        self.queue.append(learner.stats(rate))
                        t_stats, steps_at_stats = now, learner.step
                    if progress is not None and now - t_progress >= PROGRESS_PERIOD_S:
                        progress(self)
                        t_progress = now
                if evaluator.finished:
                    self.results_path = evaluator.finish()
                    while self.queue:  # the RunDone: the learner and simulator end too
                        self._route(self.queue.popleft())
                    return self.results_path
                retry_at = evaluator.start_next()
                if retry_at is not None:  # a refused env: the simulator core said why (log)
                    refusals += 1
                    if refusals > MAX_REFUSALS:
                        raise InProcessError(f"the simulator refused {refusals} evaluation "
                                             "envs in a row (see the log)")  # fmt: skip
                    time.sleep(max(0.0, retry_at - self.clock()))
                elif not self.queue:
                    raise InProcessError(
                        "nothing left to do and the evaluation is not complete (a core "
                        "refused its input: see the log)"
                    )
        finally:
            learner.close(diverged=learner.mid_step)
            sim.write_stats()
            evaluator.close()

    def _route(self, msg: Message) -> None:
        """Hand a message to the cores subscribed to its key."""
        if isinstance(msg, Frame):
            index = self.train_index.get(msg.env)
            if index is not None:
                self.learner.on_frame(index, msg)
                self.evaluator.on_frame(msg.env, msg)
            elif is_eval_env_id(msg.env):
                self.evaluator.on_frame(msg.env, msg)
        elif isinstance(msg, Command):
            self.simulator.on_command(msg.env, msg)
        elif isinstance(msg, SubtaskEvent):
            if msg.env == TRAIN_ENV:  # the evaluator follows the first training env's schedule
                self.evaluator.on_subtask_event(msg)
        elif isinstance(msg, PolicyAnnounce):
            self.evaluator.on_announce(msg)
        elif isinstance(msg, LearnerStats):
            self.evaluator.on_stats(msg)
        elif isinstance(msg, RunDone):
            self.learner.on_done(msg)
            self.simulator.on_done(msg)
        elif not isinstance(msg, EvalResult):  # results have no subscriber in the run itself
            raise TypeError(f"no route for {type(msg).__name__}")


def run_in_process(
    exp: Experiment,
    run_dir: Path,
    checkpoint_every: int,
    say: Callable[[str], None],
    log_file: Path,
) -> int:
    """``trackshift up --transport inproc``: the run in this process, its log in ``log_file``;
    the exit code (0 done, 1 failed, 2 a state file refused, 130 interrupted)."""
    from services.common.statefile import StateFileError
    from services.learner.agents import DivergenceError

    log_file.parent.mkdir(parents=True, exist_ok=True)
    handler = logging.FileHandler(log_file)
    handler.setFormatter(logging.Formatter("%(asctime)s %(levelname)s %(name)s: %(message)s"))
    log = logging.getLogger("trackshift.inproc")
    log.setLevel(logging.INFO)
    log.addHandler(handler)
    log.propagate = False
    total = sum(t.steps for t in exp.sim.schedule.subtasks)
    count = len(exp.sim.schedule.subtasks)

    def progress(run: InProcessRun) -> None:
        sub = max(run.learner.subtask, 0) + 1
        done = len(run.evaluator.plan.done)
        say(f"step {run.learner.step}/{total}, sub-task {sub}/{count}, {done} evaluations done")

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
