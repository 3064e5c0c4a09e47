"""The evaluator service over Zenoh: wiring only, the logic is :mod:`services.evaluator.core`.

Callbacks push into one queue; the main loop decodes each sample, hands it to the core and puts
what the core emits, so nothing blocks inside a callback.
"""

from __future__ import annotations

import argparse
import dataclasses
import logging
import queue
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import zenoh

from protocol.codec import RejectCounter, encode, try_decode, try_parse
from protocol.keys import TRAIN_ENV, Keys
from protocol.messages import (
    Command,
    Frame,
    LearnerStats,
    Message,
    PolicyAnnounce,
    RunDone,
    SubtaskEvent,
)
from protocol.routes import key_of
from protocol.session import publisher
from services.common.config_file import CHECKPOINT_EVERY
from services.common.ordering import digest_of
from services.common.runtime import run_service
from services.common.zenoh_peers import ZenohPeers
from services.evaluator.core import EvaluatorCore
from services.evaluator.settings import EvaluatorSettings, check_viewer_url, resolve

TRAIN = TRAIN_ENV


class EvaluatorNode:
    """Runs an :class:`~services.evaluator.core.EvaluatorCore` on a Zenoh session.

    :param session: an open Zenoh session (closed by the caller).
    :param keys: the run's keys.
    :param settings: the resolved evaluator settings.
    :param run_dir: where results go (None: only published).
    :param log: the service's logger.
    :param checkpoint_every: training steps between state files.
    """

    def __init__(
        self,
        session: zenoh.Session,
        keys: Keys,
        settings: EvaluatorSettings,
        run_dir: Path | None,
        log: logging.Logger,
        checkpoint_every: int = CHECKPOINT_EVERY,
    ) -> None:
        self.session = session
        self.keys = keys
        self.log = log
        self.inbox: queue.Queue[tuple[str, str, bytes]] = queue.Queue()
        self.done_pub: zenoh.Publisher | None = None
        # One evaluation runs at a time: the publisher of its env's commands, by key.
        self.cmd_pub: tuple[str, zenoh.Publisher] | None = None
        rejects = RejectCounter()  # malformed answers count with the core's rejections
        self.core = EvaluatorCore(
            keys, settings, run_dir, log, self._emit, ZenohPeers(session, keys, rejects),
            checkpoint_every=checkpoint_every, rejects=rejects,
        )  # fmt: skip

    def run(self, stop: Any) -> int:
        k = self.keys
        core = self.core

        def push(kind: str) -> Any:
            return lambda s: self.inbox.put((kind, str(s.key_expr), s.payload.to_bytes()))

        subs = [
            self.session.declare_subscriber(k.any_frame(), push("frame")),
            self.session.declare_subscriber(k.subtask(TRAIN), push("subtask")),
            self.session.declare_subscriber(k.policy_announce(), push("announce")),
            self.session.declare_subscriber(k.stats(), push("stats")),
        ]
        subs.append(
            self.session.liveliness().declare_subscriber(
                k.alive("simulator"),
                lambda s: self.inbox.put(("alive", str(s.key_expr),
                                          b"1" if s.kind == zenoh.SampleKind.PUT else b"")),
                history=True,
            )
        )  # fmt: skip
        self.done_pub = publisher(self.session, k.eval_done())
        resumed = core.start()
        # Subscribers first, then the token: the simulator starts the run when it sees the token,
        # and by then our subscriptions have reached it over the same link.
        token = self.session.liveliness().declare_token(k.alive("evaluator"))
        self.log.info("evaluator up: run %s, %d eval steps", k.run_id, core.settings.eval_steps)
        if resumed:
            self.log.info("resumed at training frame %d", core.train_last_seq)
        ok = False
        try:
            while not stop.is_set():
                retry_at = core.start_next()
                if retry_at is not None:
                    # The simulator refused the env or did not answer: not asked again sooner.
                    time.sleep(max(0.0, retry_at - core.clock()))
                if core.finished:
                    ok = True
                    break
                try:
                    kind, key, payload = self.inbox.get(timeout=0.2)
                except queue.Empty:
                    core.idle()
                    continue
                self._dispatch(kind, key, payload)
            if ok:
                core.finish()
                time.sleep(0.2)  # let the done message leave before the session closes
        finally:
            core.close()
            token.undeclare()
            for s in subs:
                s.undeclare()
        return 0 if ok else 1

    def _dispatch(self, kind: str, key: str, payload: bytes) -> None:
        core = self.core
        if kind == "frame":
            env = try_parse(self.keys.parse_frame, key, core.rejects)
            frame = None if env is None else try_decode(payload, Frame, key, core.rejects)
            if env is not None and frame is not None:
                core.on_frame(env, frame, digest_of(payload))
        elif kind == "stats":
            stats = try_decode(payload, LearnerStats, key, core.rejects)
            if stats is not None:
                core.on_stats(stats)
        elif kind == "alive":
            service = try_parse(self.keys.parse_alive, key, core.rejects)
            if service is not None:
                core.on_alive(service, bool(payload))
        elif kind == "subtask":
            event = try_decode(payload, SubtaskEvent, key, core.rejects)
            if event is not None:
                core.on_subtask_event(event)
        elif kind == "announce":
            ann = try_decode(payload, PolicyAnnounce, key, core.rejects)
            if ann is not None:
                core.on_announce(ann)

    def _emit(self, msg: Message) -> None:
        """Put what the core publishes: commands and the end over reliable, blocking
        publishers (never dropped), the rest with a plain put."""
        key = key_of(self.keys, msg)
        if isinstance(msg, Command):
            if self.cmd_pub is None or self.cmd_pub[0] != key:
                if self.cmd_pub is not None:
                    self.cmd_pub[1].undeclare()
                self.cmd_pub = (key, publisher(self.session, key))
            self.cmd_pub[1].put(encode(msg))
        elif isinstance(msg, RunDone) and self.done_pub is not None:
            self.done_pub.put(encode(msg))
        else:
            self.session.put(key, encode(msg))


def main(argv: Sequence[str] | None = None) -> int:
    """``trackshift evaluator``: the evaluator service alone."""
    return run_service(
        "evaluator",
        "Benchmark frozen policies and write results.json.",
        argv,
        resolve,
        EvaluatorNode,
        add_args=_add_args,
        apply_args=_apply_args,
    )


def _add_args(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--rerun-connect",
        metavar="URL",
        help="also stream the recording to the Rerun viewer at this URL "
        "(e.g. rerun+http://127.0.0.1:9876/proxy); the .rrd file is written either way",
    )


def _apply_args(settings: EvaluatorSettings, args: argparse.Namespace) -> EvaluatorSettings:
    if args.rerun_connect is None:
        return settings
    return dataclasses.replace(settings, rerun_connect=check_viewer_url(args.rerun_connect))
