"""The simulator service: serves environment instances over Zenoh, owns the sub-task schedule.

Zenoh I/O only; the world is :mod:`services.simulator.sim`, the bookkeeping
:mod:`services.simulator.runner`. Two clocks:

- **lockstep**: an env steps when the command for its pending frame arrives (deterministic, as
  fast as the learner); a pending frame is published again after ``resend_after`` seconds without
  a command, and receivers de-duplicate by ``seq``;
- **realtime**: every env ticks at 5 Hz on the wall clock; without a fresh command the last one
  holds, as on a real robot, and late commands are counted.

In both, the frame a step produces names the action applied (``Frame.applied_action``, filled
by :meth:`EnvRunner.apply`), so a driver learns from what happened, not from what it asked for.

Several training envs (``[experiment].train_envs`` = N > 1, lockstep only) are spread over
``sim_processes`` = P processes: shard k (``--shard k``) serves the envs i with i % P == k, each
running the whole schedule with ``steps // N`` steps a sub-task. Shard 0 is the simulator of a
one-env run (the evaluator's envs, token ``alive/simulator``); shard k > 0 serves only its
training envs (token ``alive/simulator-k``, no control queryable). With N > 1 the training envs
are not checkpointed, not logged and not replayed.
"""

from __future__ import annotations

import argparse
import logging
import queue
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import zenoh

from protocol.actions import CONTROL_PERIOD
from protocol.codec import RejectCounter, encode, try_decode
from protocol.errors import ProtocolError
from protocol.keys import TRAIN_ENV, Keys, simulator_service, train_env_id
from protocol.messages import Command, EnvControl, EnvControlReply, Frame, RunDone, SubtaskEvent
from protocol.session import publisher
from services.common import statefile
from services.common.runtime import (
    atomic_write_bytes,
    run_service,
    write_service_stats,
)
from services.simulator.checkpoint import dump_runner, read_runner
from services.simulator.control import Refused, check_env, check_open
from services.simulator.floor import floor_for
from services.simulator.journal import (
    ACTION_LOG,
    ActionLog,
    checkpoint_name,
    latest_checkpoint,
    regenerate,
)
from services.simulator.runner import EnvRunner, Message, Phase
from services.simulator.settings import SimSettings, resolve, with_shard, world_for
from services.simulator.tracks import known_tracks, load_track

TRAIN = TRAIN_ENV
WAIT_FOR = ("learner", "evaluator")


class SimulatorNode:
    """Serves the training env(s) of its shard (the schedule) and, shard 0, the evaluator's envs.

    :param session: an open Zenoh session (closed by the caller).
    :param keys: the run's keys.
    :param settings: the resolved simulator settings.
    :param run_dir: where the service's stats go (None: nowhere).
    """

    def __init__(
        self,
        session: zenoh.Session,
        keys: Keys,
        settings: SimSettings,
        run_dir: Path | None,
        log: logging.Logger,
        wait_for: Sequence[str] = WAIT_FOR,
    ) -> None:
        self.session = session
        self.keys = keys
        self.settings = settings
        self.run_dir = run_dir
        self.log = log
        self.wait_for = set(wait_for)
        self.rejects = RejectCounter()
        self.inbox: queue.Queue[tuple[str, Any, Any]] = queue.Queue()
        self.envs: dict[str, EnvRunner] = {}
        self.frame_pubs: dict[str, Any] = {}
        self.event_pubs: dict[str, Any] = {}
        self.alive: set[str] = set()
        self.training_started = False
        self.done = False
        self.stale = 0
        # What an open request may name: the known tracks and the schedule's own (a track
        # file the experiment names is the operator's, not the network's).
        self.allowed_tracks = set(known_tracks()) | {t.track for t in settings.schedule}
        # crash recovery (lockstep): checkpoints and the action log on disk
        self.state_dir = run_dir / "state" if run_dir is not None else None
        self.action_log: ActionLog | None = None
        self.resumed_from: int | None = None
        self._recovery_read = False
        self._recovered: tuple[EnvRunner, list[tuple[int, int]]] | None = None
        # realtime bookkeeping
        self.latest: dict[str, Command] = {}
        self.held: dict[str, int] = {}
        self.late = 0
        self.missed = 0
        self.tick_lateness: list[float] = []
        self.tick_times: list[float] = []

    # -- wiring -----------------------------------------------------------------------------
    def run(self, stop: Any) -> int:
        self._render_floors()
        self._recovery()
        k = self.keys
        if self.settings.sim_processes > 1:
            # Every shard starts its envs once all shards are up (each declares its token after
            # rendering its floors): the learner's first round needs every env's first frame, so
            # a shard starting early would only make the others' floor renders part of the run.
            shards = {simulator_service(i) for i in range(self.settings.sim_processes)}
            self.wait_for |= shards - {self.service_name}
        shard = self.settings.shard
        # Shard 0 takes every env's commands (the evaluator's envs are opened at run time);
        # another shard only those of its own training envs.
        cmd_keys = [k.any_cmd()] if shard == 0 else [k.cmd(e) for e in self._own_train_ids()]
        subs = [
            *(
                self.session.declare_subscriber(
                    key,
                    lambda s: self.inbox.put(("cmd", str(s.key_expr), s.payload.to_bytes())),
                )
                for key in cmd_keys
            ),
            self.session.declare_subscriber(
                k.eval_done(), lambda s: self.inbox.put(("done", "", s.payload.to_bytes()))
            ),
            self.session.liveliness().declare_subscriber(
                k.any_alive(), self._on_alive, history=True
            ),
        ]
        queryable = (
            self.session.declare_queryable(
                k.control(), lambda q: self.inbox.put(("control", "", q))
            )
            if shard == 0
            else None
        )
        token = self.session.liveliness().declare_token(k.alive(self.service_name))
        self.log.info(
            "simulator up: run %s, %d sub-tasks, %s clock",
            k.run_id,
            len(self.settings.schedule.subtasks),
            "realtime" if self.settings.realtime else "lockstep",
        )
        if self.settings.train_envs > 1:
            self.log.info(
                "shard %d of %d: training envs %s of %d, %s steps per sub-task each; no crash "
                "recovery of the training envs",
                shard,
                self.settings.sim_processes,
                ", ".join(self._own_train_ids()),
                self.settings.train_envs,
                "/".join(str(t.steps) for t in self.settings.env_schedule().subtasks),
            )
        try:
            if self.settings.realtime:
                self._loop_realtime(stop)
            else:
                self._loop_lockstep(stop)
        finally:
            self._write_stats()
            token.undeclare()
            if queryable is not None:
                queryable.undeclare()
            for s in subs:
                s.undeclare()
        return 0

    def _render_floors(self) -> None:
        """Render every scheduled track's floor now (0.5-5 s each), not at a sub-task's onset
        inside the timed loop, where it stalls training and the realtime clock."""
        t0 = time.perf_counter()
        names = list(dict.fromkeys(sub.track for sub in self.settings.schedule.subtasks))
        for name in names:
            floor_for(load_track(name))
        self.log.info("floors of %s ready in %.1f s", ", ".join(names), time.perf_counter() - t0)

    def _on_alive(self, sample: zenoh.Sample) -> None:
        self.inbox.put(("alive", str(sample.key_expr), sample.kind == zenoh.SampleKind.PUT))

    @property
    def service_name(self) -> str:
        """The liveliness token's and the stats file's name: ``simulator`` for shard 0, else
        ``simulator-<shard>``."""
        return simulator_service(self.settings.shard)

    def _train_ids(self) -> set[str]:
        """Every training env id of the run, whichever shard serves it."""
        return {train_env_id(i) for i in range(self.settings.train_envs)}

    def _own_train_ids(self) -> list[str]:
        return [train_env_id(i) for i in self.settings.shard_envs()]

    def _train_runner(self, index: int = 0) -> EnvRunner:
        """Training env ``index``'s runner: every sub-task for ``steps // train_envs`` steps.

        Env 0 is the one-env run's (id ``train``, the experiment's seed, stream ``train``);
        env i > 0 is seeded from the same seed on its own stream (its id), so its worlds
        differ from env 0's and are reproducible.
        """
        phases = [
            # Overrides as plain data (lists, not tuples): they travel in sub-task events.
            Phase(
                sub.track,
                world_for(self.settings.world, sub),
                sub.steps,
                sub.to_data().get("overrides", {}),
            )
            for sub in self.settings.env_schedule().subtasks
        ]
        if index == 0:
            return EnvRunner(TRAIN, phases, self.settings.seed, announce=True)
        env = train_env_id(index)
        return EnvRunner(env, phases, self.settings.seed, announce=True, stream=env)

    # -- lockstep ---------------------------------------------------------------------------
    def _loop_lockstep(self, stop: Any) -> None:
        last_activity = time.monotonic()
        while not stop.is_set() and not self.done:
            try:
                kind, key, payload = self.inbox.get(timeout=0.05)
            except queue.Empty:
                if time.monotonic() - last_activity > self.settings.resend_after:
                    self._resend_pending()
                    last_activity = time.monotonic()
                continue
            last_activity = time.monotonic()
            if kind == "cmd":
                cmd = self._decode_command(key, payload)
                if cmd is not None:
                    runner = self.envs[cmd.env]
                    if runner.pending is None or cmd.frame_seq != runner.pending.seq:
                        self.stale += 1  # a duplicate or an answer to a re-sent frame
                        continue
                    self._step(runner, cmd.action)
            else:
                self._handle_other(kind, key, payload)

    def _resend_pending(self) -> None:
        for runner in self.envs.values():
            if runner.pending is not None:
                self.frame_pubs[runner.env_id].put(encode(runner.pending))

    # -- realtime ---------------------------------------------------------------------------
    def _loop_realtime(self, stop: Any) -> None:
        next_tick: float | None = None
        while not stop.is_set() and not self.done:
            now = time.perf_counter()
            timeout = 0.05 if next_tick is None else max(0.0, next_tick - now)
            try:
                kind, key, payload = self.inbox.get(timeout=timeout)
            except queue.Empty:
                kind = ""
            if kind == "cmd":
                cmd = self._decode_command(key, payload)
                if cmd is not None:
                    runner = self.envs[cmd.env]
                    if runner.pending is not None and cmd.frame_seq == runner.pending.seq:
                        self.latest[cmd.env] = cmd
                    else:
                        self.late += 1  # it answers a frame that has already been stepped past
            elif kind:
                self._handle_other(kind, key, payload)
            if self.training_started and next_tick is None:
                next_tick = time.perf_counter() + CONTROL_PERIOD
            if next_tick is not None and time.perf_counter() >= next_tick:
                t = time.perf_counter()
                self.tick_lateness.append(t - next_tick)
                self.tick_times.append(t)
                self._tick()
                # Absolute deadlines: lateness does not accumulate into drift.
                next_tick += CONTROL_PERIOD

    def _tick(self) -> None:
        for env_id, runner in list(self.envs.items()):
            if runner.pending is None:
                continue
            cmd = self.latest.pop(env_id, None)
            if cmd is not None and cmd.frame_seq == runner.pending.seq:
                action = cmd.action
            else:
                self.missed += 1
                action = self.held.get(env_id, 0)
            self.held[env_id] = action
            self._publish(runner, runner.apply(action))

    # -- shared -----------------------------------------------------------------------------
    def _decode_command(self, key: str, payload: bytes) -> Command | None:
        try:
            env = self.keys.parse_cmd(key)
        except ProtocolError as exc:
            self.rejects.reject(key, exc.reason)
            return None
        cmd = try_decode(payload, Command, key, self.rejects)
        if cmd is None:
            return None
        if cmd.env != env:
            self.rejects.reject(key, "env_mismatch")
            return None
        if env not in self.envs:
            if env in self._train_ids() - set(self._own_train_ids()):
                return None  # another shard's training env: its commands are not ours
            self.rejects.reject(key, "unknown_env")
            return None
        return cmd

    def _handle_other(self, kind: str, key: str, payload: Any) -> None:
        if kind == "alive":
            try:
                service = self.keys.parse_alive(key)
            except ProtocolError as exc:
                self.rejects.reject(key, exc.reason)
                return
            if payload:
                self.alive.add(service)
            else:
                self.alive.discard(service)
            if not self.training_started and self.wait_for <= self.alive:
                self.log.info("%s present: starting the schedule", ", ".join(sorted(self.alive)))
                self._start_training()
        elif kind == "control":
            self._on_control(payload)
        elif kind == "done":
            self._on_done(payload)

    def _on_done(self, payload: bytes) -> None:
        """The run's end, believed only once this process's schedule is done (it published
        ``schedule_done``): the evaluator cannot have finished before."""
        key = self.keys.eval_done()
        if try_decode(payload, RunDone, key, self.rejects) is None:
            return
        own = [self.envs.get(env) for env in self._own_train_ids()]
        if not self.training_started or not all(r is not None and r.done for r in own):
            self.rejects.reject(key, "premature_done")
            self.log.warning("RunDone refused: the schedule is not done")
            return
        self.log.info("run done")
        self.done = True

    def _on_control(self, query: zenoh.Query) -> None:
        """Answer a control request. Everything a request asks for is checked and done (an env
        opened: track loaded, first frame made) before the reply, so a bad request is a refusal
        (``ok = false``, counted ``control_refused``) and never an error after an ``ok``."""
        key = self.keys.control()
        raw = query.payload.to_bytes() if query.payload is not None else b""
        request = try_decode(raw, EnvControl, key, self.rejects)
        runner: EnvRunner | None = None
        opened: list[Message] = []
        replay: list[Message] = []
        if request is None:
            reply = EnvControlReply(env="-", ok=False, error="malformed request")
        else:
            try:
                if request.op == "replay":
                    replay = self._replay(request)
                elif request.op == "close":
                    check_env(request.env)
                    if self.envs.pop(request.env, None) is None:
                        raise Refused(f"no env {request.env!r} is open")
                else:
                    runner, opened = self._open(request)
                reply = EnvControlReply(env=request.env, ok=True, error="")
            except Refused as exc:
                reply = EnvControlReply(env=request.env, ok=False, error=str(exc)[:2000])
            except Exception as exc:  # a request must never take the service down
                self.log.exception("control request %s %s failed", request.op, request.env)
                reply = EnvControlReply(env=request.env, ok=False,
                                        error=f"failed: {type(exc).__name__}")  # fmt: skip
            if not reply.ok:
                self.rejects.reject(key, "control_refused")
                self.log.warning("refused %s of env %s: %s", request.op, request.env,
                                 reply.error)  # fmt: skip
        try:
            query.reply(key, encode(reply))
        except zenoh.ZError as exc:  # the asker gave up waiting: what it asked is done anyway
            self.log.warning("control reply not sent: %s", exc)
        query.drop()
        if replay:
            self.log.info("replaying %d messages of %s from seq %d", len(replay), TRAIN,
                          request.from_seq if request else 0)  # fmt: skip
            for msg in replay:
                pubs = self.frame_pubs if isinstance(msg, Frame) else self.event_pubs
                pubs[TRAIN].put(encode(msg))
        if runner is not None:
            self._add_env(runner)
            self._publish(runner, opened)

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
        world = check_open(
            request.env,
            request.track,
            request.overrides,
            base=self.settings.world,
            tracks=self.allowed_tracks,
            open_envs=open_envs,
        )
        phase = Phase(request.track, world, None, dict(request.overrides))
        runner = EnvRunner(request.env, [phase], request.seed, stream="eval")
        return runner, runner.start()

    # -- crash recovery ---------------------------------------------------------------------
    def _start_training(self) -> None:
        """Open the training env: from its checkpoint and action log when a run is resumed.
        With several training envs, open this shard's afresh (no recovery)."""
        self.training_started = True
        if self.settings.train_envs > 1:
            for index in self.settings.shard_envs():
                runner = self._train_runner(index)
                self._add_env(runner)
                self._publish(runner, runner.start())
            return
        recovery = self._recovery()
        recover = recovery is not None
        if recovery is not None:
            runner, logged = recovery
            self._add_env(runner)
            start_step = runner.step_count
            messages: list[Message] = []
            if runner.pending is not None:
                messages.append(runner.pending)
            for seq, action in logged:
                if runner.pending is None or seq < runner.pending.seq:
                    continue  # written before the checkpoint was
                if seq != runner.pending.seq:
                    self.log.error("action log jumps from seq %d to %d; stopping replay there",
                                   runner.pending.seq, seq)  # fmt: skip
                    break
                messages += runner.apply(action)
            self.resumed_from = start_step
            self.log.info(
                "resumed the training env at step %d (checkpoint at step %d)",
                runner.step_count,
                start_step,
            )
            # Peers saw most of these already and de-duplicate; what a crash kept from them
            # (the step's frames after the action was logged) they get now.
            self._publish(runner, messages)
        else:
            runner = self._train_runner()
            self._add_env(runner)
            self._publish(runner, runner.start())
        if self.state_dir is not None and not self.settings.realtime:
            self.action_log = ActionLog(self.state_dir / ACTION_LOG)
            if not recover:
                self._checkpoint(runner)

    def _recovery(self) -> tuple[EnvRunner, list[tuple[int, int]]] | None:
        """The training env from its newest checkpoint and the action log (lockstep, one
        training env), None when the run has no checkpoint yet. Read once: ``run`` reads it at
        start-up, so that a bad file stops the service before any peer waits for it.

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
        expected = self._train_runner()
        mine = (expected.env_id, expected.seed, expected.stream, expected.phases)
        if (runner.env_id, runner.seed, runner.stream, runner.phases) != mine:
            raise statefile.refuse(statefile.label_of(path), "made for another schedule or seed "
                                   "than this run's")  # fmt: skip

    def _step(self, runner: EnvRunner, action: int) -> None:
        """Apply a lockstep command: logged first, so a restart can re-apply it (one training
        env only: the action log exists only then)."""
        train = runner.env_id == TRAIN
        if train and self.action_log is not None:
            assert runner.pending is not None
            self.action_log.append(runner.pending.seq, action)
        before = runner.step_count
        self._publish(runner, runner.apply(action))
        every = self.settings.checkpoint_every
        if (
            train
            and self.action_log is not None
            and runner.step_count != before
            and runner.step_count % every == 0
        ):
            self._checkpoint(runner)

    def _checkpoint(self, runner: EnvRunner) -> None:
        if self.state_dir is None:
            return
        # One file per checkpoint, and the action log kept whole: together they regenerate
        # any frame of the run, for a peer however far behind it restarts (``regenerate``).
        seq = runner.pending.seq if runner.pending is not None else runner.seq
        name = checkpoint_name(runner.step_count, seq)
        atomic_write_bytes(self.state_dir / name, dump_runner(runner))

    def _add_env(self, runner: EnvRunner) -> None:
        self.envs[runner.env_id] = runner
        if runner.env_id not in self.frame_pubs:
            self.frame_pubs[runner.env_id] = publisher(self.session, self.keys.frame(runner.env_id))
            self.event_pubs[runner.env_id] = publisher(
                self.session, self.keys.subtask(runner.env_id)
            )

    def _publish(self, runner: EnvRunner, messages: list[Message]) -> None:
        for msg in messages:
            if isinstance(msg, Frame):
                self.frame_pubs[runner.env_id].put(encode(msg))
            elif isinstance(msg, SubtaskEvent):
                self.event_pubs[runner.env_id].put(encode(msg))
                self.log.info(
                    "sub-task %d %s (%s) at step %d", msg.index, msg.kind, msg.track, msg.at_step
                )

    def tick_stats(self) -> dict[str, float | int]:
        """Realtime clock quality: rate over the run and lateness percentiles (seconds)."""
        if len(self.tick_times) < 2:
            return {"ticks": len(self.tick_times)}
        lateness = np.asarray(self.tick_lateness)
        span = self.tick_times[-1] - self.tick_times[0]
        return {
            "ticks": len(self.tick_times),
            "rate_hz": (len(self.tick_times) - 1) / span,
            "lateness_p50_s": float(np.percentile(lateness, 50)),
            "lateness_p99_s": float(np.percentile(lateness, 99)),
            "missed_commands": self.missed,
            "late_commands": self.late,
        }

    def _write_stats(self) -> None:
        extra: dict[str, Any] = {"stale_commands": self.stale}
        if self.settings.train_envs > 1:
            extra["shard"] = self.settings.shard
            extra["train_envs"] = self._own_train_ids()
        if self.settings.realtime:
            extra["realtime"] = self.tick_stats()
            self.log.info("realtime clock: %s", extra["realtime"])
        write_service_stats(
            self.run_dir, self.service_name, self.rejects.as_dict(), self.log, **extra
        )


def main(argv: Sequence[str] | None = None) -> int:
    """``trackshift simulator``: the simulator service alone."""
    return run_service(
        "simulator",
        "Serve the world and the sub-task schedule over Zenoh.",
        argv,
        resolve,
        lambda session, keys, settings, run_dir, log, _every: SimulatorNode(
            session, keys, settings, run_dir, log
        ),
        add_args=_add_shard_flag,
        apply_args=lambda settings, args: with_shard(settings, args.shard),
    )


def _add_shard_flag(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--shard",
        type=int,
        default=0,
        metavar="K",
        help="this process's share of the training envs when [experiment].sim_processes > 1: "
        "envs i with i %% sim_processes == K (default 0, which also serves the evaluator)",
    )
