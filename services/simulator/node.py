"""The simulator service over Zenoh: the wiring of :class:`~services.simulator.core.SimulatorCore`.

The logic (envs, schedule, commands, control requests, crash recovery, stats) is the core's; the
node declares the publishers, subscribers, the control queryable and the liveliness token,
decodes what arrives and calls the core, and runs the clocks' timers: lockstep, the resend of
pending frames after ``resend_after`` seconds without a command; realtime, the 5 Hz ticks on
absolute deadlines.

Shard 0 (``--shard 0``, token ``alive/simulator``) takes every env's commands and answers
control requests; shard k > 0 (token ``alive/simulator-k``, no control queryable) only its
training envs' commands.
"""

from __future__ import annotations

import argparse
import logging
import queue
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import zenoh

from protocol.actions import CONTROL_PERIOD
from protocol.codec import encode, try_decode, try_parse
from protocol.keys import Keys
from protocol.messages import Command, EnvControl, EnvControlReply, RunDone
from protocol.session import Publishers
from services.common.runtime import run_service
from services.simulator.core import WAIT_FOR, SimulatorCore
from services.simulator.runner import Message as EnvMessage
from services.simulator.settings import SimSettings, resolve, with_shard

__all__ = ["SimulatorNode", "answer_control", "main"]


def answer_control(core: SimulatorCore, raw: bytes) -> tuple[EnvControlReply, list[EnvMessage]]:
    """A control query's payload answered by ``core``: a malformed one is counted (in
    ``core.rejects``) and refused as such, without reaching the core.

    :returns: the reply and the messages to publish once it is sent.
    """
    request = try_decode(raw, EnvControl, core.keys.control(), core.rejects)
    if request is None:
        return EnvControlReply(env="-", ok=False, error="malformed request"), []
    return core.on_control(request)


class SimulatorNode:
    """Runs a :class:`SimulatorCore` over Zenoh.

    :param session: an open Zenoh session (closed by the caller).
    :param keys: the run's keys.
    :param settings: the resolved simulator settings.
    :param run_dir: where the service's stats and state go (None: nowhere).
    :param log: the service's logger.
    :param wait_for: the services to wait for before the schedule starts.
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
        self.log = log
        self.inbox: queue.Queue[tuple[str, Any, Any]] = queue.Queue()
        self.out = Publishers(session, keys)
        self.core = SimulatorCore(keys, settings, run_dir, log, self.out.put, wait_for=wait_for)

    def run(self, stop: Any) -> int:
        core, k = self.core, self.keys
        settings = core.settings
        core.prepare()
        shard = settings.shard
        # Shard 0 takes every env's commands (the evaluator's envs are opened at run time);
        # another shard only those of its own training envs.
        cmd_keys = [k.any_cmd()] if shard == 0 else [k.cmd(e) for e in core.own_train_ids()]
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
        token = self.session.liveliness().declare_token(k.alive(core.service_name))
        self.log.info(
            "simulator up: run %s, %d sub-tasks, %s clock",
            k.run_id,
            len(settings.schedule.subtasks),
            "realtime" if settings.realtime else "lockstep",
        )
        if settings.train_envs > 1:
            self.log.info(
                "shard %d of %d: training envs %s of %d, %s steps per sub-task each; no crash "
                "recovery of the training envs",
                shard,
                settings.sim_processes,
                ", ".join(core.own_train_ids()),
                settings.train_envs,
                "/".join(str(t.steps) for t in settings.env_schedule().subtasks),
            )
        try:
            if settings.realtime:
                self._loop_realtime(stop)
            else:
                self._loop_lockstep(stop)
        finally:
            core.write_stats()
            # zenoh's stubs leave undeclare() and drop() untyped
            token.undeclare()
            if queryable is not None:
                queryable.undeclare()
            for s in subs:
                s.undeclare()
        return 0

    def _on_alive(self, sample: zenoh.Sample) -> None:
        self.inbox.put(("alive", str(sample.key_expr), sample.kind == zenoh.SampleKind.PUT))

    # -- loops ------------------------------------------------------------------------------
    def _loop_lockstep(self, stop: Any) -> None:
        last_activity = time.monotonic()
        while not stop.is_set() and not self.core.done:
            try:
                kind, key, payload = self.inbox.get(timeout=0.05)
            except queue.Empty:
                if time.monotonic() - last_activity > self.core.settings.resend_after:
                    self.core.resend_pending()
                    last_activity = time.monotonic()
                continue
            last_activity = time.monotonic()
            self._handle(kind, key, payload)

    def _loop_realtime(self, stop: Any) -> None:
        # The core's default clock is perf_counter too: the deadlines are on its clock.
        next_tick: float | None = None
        while not stop.is_set() and not self.core.done:
            now = time.perf_counter()
            timeout = 0.05 if next_tick is None else max(0.0, next_tick - now)
            try:
                kind, key, payload = self.inbox.get(timeout=timeout)
            except queue.Empty:
                kind = ""
            if kind:
                self._handle(kind, key, payload)
            if self.core.started and next_tick is None:
                next_tick = time.perf_counter() + CONTROL_PERIOD
            if next_tick is not None and time.perf_counter() >= next_tick:
                self.core.tick(next_tick)
                # Absolute deadlines: lateness does not accumulate into drift.
                next_tick += CONTROL_PERIOD

    # -- what arrives -----------------------------------------------------------------------
    def _handle(self, kind: str, key: str, payload: Any) -> None:
        core = self.core
        if kind == "cmd":
            env = try_parse(self.keys.parse_cmd, key, core.rejects)
            cmd = None if env is None else try_decode(payload, Command, key, core.rejects)
            if env is not None and cmd is not None:
                core.on_command(env, cmd)
        elif kind == "alive":
            service = try_parse(self.keys.parse_alive, key, core.rejects)
            if service is not None:
                core.on_alive(service, bool(payload))
        elif kind == "control":
            self._on_control(payload)
        elif kind == "done":
            done = try_decode(payload, RunDone, self.keys.eval_done(), core.rejects)
            if done is not None:
                core.on_done(done)

    def _on_control(self, query: zenoh.Query) -> None:
        """Reply to a control query, then publish what the core asked to follow the reply."""
        raw = query.payload.to_bytes() if query.payload is not None else b""
        reply, after = answer_control(self.core, raw)
        try:
            query.reply(self.keys.control(), encode(reply))
        except zenoh.ZError as exc:  # the asker gave up waiting: what it asked is done anyway
            self.log.warning("control reply not sent: %s", exc)
        query.drop()
        for msg in after:
            self.out.put(msg)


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
