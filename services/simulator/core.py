"""The simulator service's logic, free of the transport: envs, schedule, commands, control requests.

A :class:`SimulatorCore` takes decoded messages by method calls and publishes through an injected
``emit``; the node (:mod:`services.simulator.node`) only moves bytes over Zenoh and runs the
timers. The world is :mod:`services.simulator.sim`, the bookkeeping of one env
:mod:`services.simulator.runner`. Two clocks:

- **lockstep**: an env steps when the command for its pending frame arrives (deterministic, as
  fast as the learner); the node calls :meth:`SimulatorCore.resend_pending` after
  ``resend_after`` seconds without a command, and receivers de-duplicate by ``seq``;
- **realtime**: every env ticks at 5 Hz (the node calls :meth:`SimulatorCore.tick` on its
  deadlines); without a fresh command the last one holds, as on a real robot, and late commands
  are counted.

In both, the frame a step produces names the action applied (``Frame.applied_action``, filled
by :meth:`EnvRunner.apply`), so a driver learns from what happened, not from what it asked for.

Several training envs (``[experiment].train_envs`` = N > 1, lockstep only) are spread over
``sim_processes`` = P processes: shard k serves the envs i with i % P == k, each running the
whole schedule with ``steps // N`` steps a sub-task. Shard 0 is the simulator of a one-env run
(the evaluator's envs, service ``simulator``); shard k > 0 serves only its training envs
(service ``simulator-k``). With N > 1 the training envs are not checkpointed, not logged and not
replayed.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from protocol.codec import RejectCounter
from protocol.keys import TRAIN_ENV, Keys, simulator_service, train_env_id
from protocol.messages import Command, EnvControl, EnvControlReply, RunDone, SubtaskEvent
from services.common import statefile
from services.common.peers import Emit
from services.common.runtime import write_service_stats
from services.common.track_lines import write_line
from services.simulator.checkpoint import read_runner
from services.simulator.control import Refused, check_env, check_open
from services.simulator.floor import floor_for
from services.simulator.journal import (
    ACTION_LOG,
    ActionLog,
    latest_checkpoint,
    regenerate,
    replay_actions,
    write_checkpoint,
)
from services.simulator.runner import EnvRunner, Message, Phase
from services.simulator.settings import SimSettings
from services.simulator.tracks import known_tracks, load_track

TRAIN = TRAIN_ENV
WAIT_FOR = ("learner", "evaluator")
"""The services whose presence starts the schedule (shards > 1 add the other shards)."""


class SimulatorCore:
    """Serves the training env(s) of its shard (the schedule) and, shard 0, the evaluator's envs.

    :param keys: the run's keys (the keys rejections are counted under).
    :param settings: the resolved simulator settings.
    :param run_dir: where the stats and the crash-recovery state go (None: nowhere).
    :param log: the service's logger.
    :param emit: publishes one frame or sub-task event.
    :param wait_for: the services to wait for before the schedule starts.
    :param clock: seconds, for the floors' render time and the realtime ticks' timing.
    """

    def __init__(
        self,
        keys: Keys,
        settings: SimSettings,
        run_dir: Path | None,
        log: logging.Logger,
        emit: Emit,
        *,
        wait_for: Sequence[str] = WAIT_FOR,
        clock: Callable[[], float] = time.perf_counter,
    ) -> None:
        self.keys = keys
        self.settings = settings
        self.run_dir = run_dir
        self.log = log
        self.emit = emit
        self.clock = clock
        self.wait_for = set(wait_for)
        if settings.sim_processes > 1:
            # Every shard starts its envs once all shards are up (each declares its token after
            # rendering its floors): the learner's first round needs every env's first frame, so
            # a shard starting early would only make the others' floor renders part of the run.
            shards = {simulator_service(i) for i in range(settings.sim_processes)}
            self.wait_for |= shards - {self.service_name}
        self.rejects = RejectCounter()
        self.envs: dict[str, EnvRunner] = {}
        """The open envs by id (read only: the core opens and closes them)."""
        self.alive: set[str] = set()
        self.stale = 0
        """Lockstep commands that answer no pending frame (duplicates, answers to re-sends)."""
        self._started = False
        self._done = False
        # What an open request may name: the known tracks and the schedule's own (a track
        # file the experiment names is the operator's, not the network's).
        self.allowed_tracks = set(known_tracks()) | {t.track for t in settings.schedule}
        # crash recovery (lockstep): checkpoints and the action log on disk
        self.state_dir = run_dir / "state" if run_dir is not None else None
        self._action_log: ActionLog | None = None
        self.resumed_from: int | None = None
        """The step of the checkpoint the training env resumed from (None: a fresh start)."""
        self._recovery_read = False
        self._recovered: tuple[EnvRunner, list[tuple[int, int]]] | None = None
        # realtime bookkeeping
        self._latest: dict[str, Command] = {}
        self._held: dict[str, int] = {}
        self.late = 0
        """Realtime commands that came after their frame was stepped past."""
        self.missed = 0
        """Realtime ticks of an env without a fresh command (the previous action held)."""
        self._tick_lateness: list[float] = []
        self._tick_times: list[float] = []

    # -- identity ---------------------------------------------------------------------------
    @property
    def service_name(self) -> str:
        """The liveliness token's and the stats file's name: ``simulator`` for shard 0, else
        ``simulator-<shard>``."""
        return simulator_service(self.settings.shard)

    @property
    def started(self) -> bool:
        """Whether the schedule has started (its training envs are open)."""
        return self._started

    @property
    def done(self) -> bool:
        """Whether the run is over (a believed `RunDone`): the node stops."""
        return self._done

    def own_train_ids(self) -> list[str]:
        """The ids of the training envs this shard serves."""
        return [train_env_id(i) for i in self.settings.shard_envs()]

    def _train_ids(self) -> set[str]:
        """Every training env id of the run, whichever shard serves it."""
        return {train_env_id(i) for i in range(self.settings.train_envs)}

    def train_runner(self, index: int = 0) -> EnvRunner:
        """Training env ``index``'s runner, fresh: every sub-task for ``steps // train_envs``
        steps.

        Env 0 is the one-env run's (id ``train``, the experiment's seed, stream ``train``);
        env i > 0 is seeded from the same seed on its own stream (its id), so its worlds
        differ from env 0's and are reproducible.
        """
        phases = [
            # Overrides as plain data (lists, not tuples): they travel in sub-task events.
            Phase.of(sub.track, self.settings.world, sub.steps, sub.to_data().get("overrides", {}))
            for sub in self.settings.env_schedule().subtasks
        ]
        if index == 0:
            return EnvRunner(TRAIN, phases, self.settings.seed, announce=True)
        env = train_env_id(index)
        return EnvRunner(env, phases, self.settings.seed, announce=True, stream=env)

    # -- start-up ---------------------------------------------------------------------------
    def prepare(self) -> None:
        """What start-up does before any peer waits for this service: render every scheduled
        track's floor (0.5-5 s each; at a sub-task's onset it would stall training and the
        realtime clock) and read the crash-recovery state.

        :raises StateFileError: a checkpoint or action log that cannot be resumed from.
        """
        t0 = self.clock()
        names = list(dict.fromkeys(sub.track for sub in self.settings.schedule.subtasks))
        for name in names:
            track = load_track(name)
            floor_for(track)
            if self.run_dir is not None and self.settings.shard == 0:
                # The evaluator's recording draws the line; it may not load tracks itself.
                write_line(self.run_dir, name, track.points)
        self.log.info("floors of %s ready in %.1f s", ", ".join(names), self.clock() - t0)
        self._recovery()

    def on_alive(self, service: str, present: bool) -> None:
        """A service's liveliness token came (``present``) or went; the schedule starts once
        every awaited service is present.

        :raises StateFileError: the recovery, read now if :meth:`prepare` did not, is unusable.
        """
        if present:
            self.alive.add(service)
        else:
            self.alive.discard(service)
        if not self._started and self.wait_for <= self.alive:
            self.log.info("%s present: starting the schedule", ", ".join(sorted(self.alive)))
            self._start_training()

    def _start_training(self) -> None:
        """Open the training env: from its checkpoint and action log when a run is resumed.
        With several training envs, open this shard's afresh (no recovery)."""
        self._started = True
        if self.settings.train_envs > 1:
            for index in self.settings.shard_envs():
                runner = self.train_runner(index)
                self.envs[runner.env_id] = runner
                self._publish(runner.start())
            return
        recovery = self._recovery()
        if recovery is not None:
            runner, logged = recovery
            self.envs[runner.env_id] = runner
            start_step = runner.step_count
            replayed = replay_actions(runner, logged)
            if replayed.jump is not None:
                self.log.error("action log jumps from seq %d to %d; stopping replay there",
                               *replayed.jump)  # fmt: skip
            self.resumed_from = start_step
            self.log.info(
                "resumed the training env at step %d (checkpoint at step %d)",
                runner.step_count,
                start_step,
            )
            # Peers saw most of these already and de-duplicate; what a crash kept from them
            # (the step's frames after the action was logged) they get now.
            self._publish(replayed.messages)
        else:
            runner = self.train_runner()
            self.envs[runner.env_id] = runner
            self._publish(runner.start())
        if self.state_dir is not None and not self.settings.realtime:
            self._action_log = ActionLog(self.state_dir / ACTION_LOG)
            if recovery is None:
                write_checkpoint(self.state_dir, runner)

    def _recovery(self) -> tuple[EnvRunner, list[tuple[int, int]]] | None:
        """The training env from its newest checkpoint and the action log (lockstep, one
        training env), None when the run has no checkpoint yet. Read once: :meth:`prepare`
        reads it at start-up, so that a bad file stops the service before any peer waits for it.

        :raises StateFileError: a checkpoint or log that cannot be resumed from.
        """
        if not self._recovery_read:
            self._recovery_read = True
            self._recovered = self._read_recovery()
        return self._recovered

    def _read_recovery(self) -> tuple[EnvRunner, list[tuple[int, int]]] | None:
        if self.state_dir is None or self.settings.realtime or self.settings.train_envs > 1:
            return None
        ckpt = latest_checkpoint(self.state_dir)
        if ckpt is None:
            return None
        runner = read_runner(ckpt)
        self._check_schedule(runner, ckpt)
        return runner, ActionLog.read(self.state_dir / ACTION_LOG)

    def _check_schedule(self, runner: EnvRunner, path: Path) -> None:
        """Refuse a checkpoint of another schedule, seed or env than this run's.

        :raises StateFileError: naming the file.
        """
        expected = self.train_runner()
        mine = (expected.env_id, expected.seed, expected.stream, expected.phases)
        if (runner.env_id, runner.seed, runner.stream, runner.phases) != mine:
            raise statefile.refuse(statefile.label_of(path), "made for another schedule or seed "
                                   "than this run's")  # fmt: skip

    # -- commands ---------------------------------------------------------------------------
    def on_command(self, env: str, cmd: Command) -> None:
        """A command that arrived on env ``env``'s command key. Lockstep: it steps the env when
        it answers the pending frame (else it is counted stale). Realtime: it is kept for the
        next :meth:`tick` (else it is counted late).

        :param env: the env id of the key it arrived on (the command must name the same).
        """
        key = self.keys.cmd(env)
        if cmd.env != env:
            self.rejects.reject(key, "env_mismatch")
            return
        runner = self.envs.get(env)
        if runner is None:
            if env in self._train_ids() - set(self.own_train_ids()):
                return  # another shard's training env: its commands are not ours
            self.rejects.reject(key, "unknown_env")
            return
        fresh = runner.pending is not None and cmd.frame_seq == runner.pending.seq
        if self.settings.realtime:
            if fresh:
                self._latest[env] = cmd
            else:
                self.late += 1  # it answers a frame that has already been stepped past
        elif fresh:
            self._step(runner, cmd.action)
        else:
            self.stale += 1  # a duplicate or an answer to a re-sent frame

    def _step(self, runner: EnvRunner, action: int) -> None:
        """Apply a lockstep command: logged first, so a restart can re-apply it (one training
        env only: the action log exists only then)."""
        train = runner.env_id == TRAIN
        if train and self._action_log is not None:
            assert runner.pending is not None
            self._action_log.append(runner.pending.seq, action)
        before = runner.step_count
        self._publish(runner.apply(action))
        every = self.settings.checkpoint_every
        if (
            train
            and self._action_log is not None
            and self.state_dir is not None
            and runner.step_count != before
            and runner.step_count % every == 0
        ):
            write_checkpoint(self.state_dir, runner)

    def resend_pending(self) -> None:
        """Publish every env's pending frame again (lockstep: no command came for a while)."""
        for runner in self.envs.values():
            if runner.pending is not None:
                self.emit(runner.pending)

    def tick(self, due: float | None = None) -> None:
        """One realtime control step of every env: its fresh command's action, or the previous
        one held (counted missed; 0 before any command).

        :param due: the tick's deadline on the core's clock, for the lateness figures (None:
            now, no lateness).
        """
        t = self.clock()
        self._tick_lateness.append(0.0 if due is None else t - due)
        self._tick_times.append(t)
        for env_id, runner in list(self.envs.items()):
            if runner.pending is None:
                continue
            cmd = self._latest.pop(env_id, None)
            if cmd is not None and cmd.frame_seq == runner.pending.seq:
                action = cmd.action
            else:
                self.missed += 1
                action = self._held.get(env_id, 0)
            self._held[env_id] = action
            self._publish(runner.apply(action))

    # -- control requests -------------------------------------------------------------------
    def on_control(self, request: EnvControl) -> tuple[EnvControlReply, list[Message]]:
        """Answer a control request. Everything it asks for is checked and done (an env opened:
        track loaded, first frame made) before the reply, so a bad request is a refusal
        (``ok = false``, counted ``control_refused``) and never an error after an ``ok``.

        :returns: the reply, and the messages to publish once it is sent (a replay, an opened
            env's first messages).
        """
        after: list[Message] = []
        try:
            if request.op == "replay":
                after = self._replay(request)
            elif request.op == "close":
                check_env(request.env)
                if self.envs.pop(request.env, None) is None:
                    raise Refused(f"no env {request.env!r} is open")
            else:
                runner, after = self._open(request)
                self.envs[runner.env_id] = runner
            reply = EnvControlReply(env=request.env, ok=True, error="")
        except Refused as exc:
            reply = EnvControlReply(env=request.env, ok=False, error=str(exc)[:2000])
        except Exception as exc:  # a request must never take the service down
            self.log.exception("control request %s %s failed", request.op, request.env)
            reply = EnvControlReply(env=request.env, ok=False,
                                    error=f"failed: {type(exc).__name__}")  # fmt: skip
        if not reply.ok:
            self.rejects.reject(self.keys.control(), "control_refused")
            self.log.warning("refused %s of env %s: %s", request.op, request.env,
                             reply.error)  # fmt: skip
        elif request.op == "replay" and after:
            self.log.info("replaying %d messages of %s from seq %d", len(after), TRAIN,
                          request.from_seq)  # fmt: skip
        return reply, after

    def _replay(self, request: EnvControl) -> list[Message]:
        """The training env's messages from ``request.from_seq`` on (none when nothing is
        missing: the request's seq is past the last frame).

        :raises Refused: this simulator cannot replay that env.
        """
        live = self.envs.get(TRAIN)
        if self.settings.train_envs > 1:
            # No checkpoints nor action log to regenerate frames from.
            raise Refused("replay needs train_envs = 1")
        if request.env != TRAIN or live is None or self.state_dir is None:
            raise Refused("only a running, checkpointed train env replays")
        try:
            return regenerate(self.state_dir, request.from_seq, live.seq)
        except ValueError as exc:
            raise Refused(str(exc)) from None

    def _open(self, request: EnvControl) -> tuple[EnvRunner, list[Message]]:
        """An evaluation env on a known track, started: its runner and first messages.

        :raises Refused: the request fails a check (:func:`control.check_open`).
        """
        open_envs = [e for e in self.envs if e not in self._train_ids()]
        worlds, period = check_open(
            request.env,
            request.track,
            request.overrides,
            base=self.settings.world,
            tracks=self.allowed_tracks,
            open_envs=open_envs,
        )
        mix = worlds if period else ()
        phase = Phase(request.track, worlds[0], None, dict(request.overrides), mix, period)
        runner = EnvRunner(request.env, [phase], request.seed, stream="eval")
        return runner, runner.start()

    # -- the run's end ----------------------------------------------------------------------
    def on_done(self, msg: RunDone) -> None:
        """The run's end, believed only once this process's schedule is done (it published
        ``schedule_done``): the evaluator cannot have finished before."""
        own = [self.envs.get(env) for env in self.own_train_ids()]
        if not self._started or not all(r is not None and r.done for r in own):
            self.rejects.reject(self.keys.eval_done(), "premature_done")
            self.log.warning("RunDone refused: the schedule is not done")
            return
        self.log.info("run done")
        self._done = True

    # -- publishing and stats ---------------------------------------------------------------
    def _publish(self, messages: list[Message]) -> None:
        for msg in messages:
            self.emit(msg)
            if isinstance(msg, SubtaskEvent):
                self.log.info(
                    "sub-task %d %s (%s) at step %d", msg.index, msg.kind, msg.track, msg.at_step
                )

    def tick_stats(self) -> dict[str, float | int]:
        """Realtime clock quality: rate over the run and lateness percentiles (seconds)."""
        if len(self._tick_times) < 2:
            return {"ticks": len(self._tick_times)}
        lateness = np.asarray(self._tick_lateness)
        span = self._tick_times[-1] - self._tick_times[0]
        return {
            "ticks": len(self._tick_times),
            "rate_hz": (len(self._tick_times) - 1) / span,
            "lateness_p50_s": float(np.percentile(lateness, 50)),
            "lateness_p99_s": float(np.percentile(lateness, 99)),
            "missed_commands": self.missed,
            "late_commands": self.late,
        }

    def stats(self) -> dict[str, Any]:
        """The service's own figures in its stats file (beside the rejections)."""
        extra: dict[str, Any] = {"stale_commands": self.stale}
        if self.settings.train_envs > 1:
            extra["shard"] = self.settings.shard
            extra["train_envs"] = self.own_train_ids()
        if self.settings.realtime:
            extra["realtime"] = self.tick_stats()
        return extra

    def write_stats(self) -> None:
        """Write ``RUN/stats/<service>.json`` (:func:`write_service_stats`)."""
        extra = self.stats()
        if self.settings.realtime:
            self.log.info("realtime clock: %s", extra["realtime"])
        write_service_stats(
            self.run_dir, self.service_name, self.rejects.as_dict(), self.log, **extra
        )
