"""The learner service over Zenoh: wiring only; the RL loop is :mod:`services.learner.core`.

Callbacks never block: they push into one queue that the main loop drains, so frames are
handled in order. The snapshot queryable answers from the core's stored snapshots in Zenoh's
thread (a dict lookup and a reply).
"""

from __future__ import annotations

import logging
import queue
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import zenoh

from protocol.codec import RejectCounter, try_decode, try_parse
from protocol.keys import Keys
from protocol.messages import Frame, RunDone
from protocol.session import Publishers
from services.common.config_file import CHECKPOINT_EVERY
from services.common.ordering import digest_of
from services.common.runtime import StopFlag, run_service
from services.common.zenoh_peers import ZenohPeers
from services.learner.core import LearnerCore
from services.learner.errors import DivergenceError
from services.learner.settings import LearnerSettings, resolve

STATS_PERIOD_S = 0.5
REPLAY_TIMEOUT_S = 5.0


class LearnerNode:
    """The learner on the run's training env(s).

    :param session: an open Zenoh session (closed by the caller).
    :param keys: the run's keys.
    :param settings: the resolved learner settings.
    :param run_dir: where checkpoints and snapshots go (None: nowhere).
    :param log: the service's logger.
    :param checkpoint_every: training steps between checkpoints.
    """

    def __init__(
        self,
        session: zenoh.Session,
        keys: Keys,
        settings: LearnerSettings,
        run_dir: Path | None,
        log: logging.Logger,
        checkpoint_every: int = CHECKPOINT_EVERY,
    ) -> None:
        self.session = session
        self.keys = keys
        self.log = log
        self.inbox: queue.Queue[tuple[str, Any]] = queue.Queue()
        self.out = Publishers(session, keys)
        rejects = RejectCounter()
        self.core = LearnerCore(
            keys,
            settings,
            run_dir,
            log,
            self.out.put,
            ZenohPeers(session, keys, rejects, control_timeout=REPLAY_TIMEOUT_S),
            checkpoint_every,
            rejects=rejects,
        )

    def run(self, stop: StopFlag) -> int:
        k, core = self.keys, self.core
        subs: list[Any] = []
        for index, env in enumerate(core.envs):
            subs.append(self.session.declare_subscriber(k.frame(env.env_id), self._frames(index)))
        subs.append(
            self.session.declare_subscriber(
                k.eval_done(), lambda s: self.inbox.put(("done", s.payload.to_bytes()))
            )
        )
        subs.append(
            self.session.liveliness().declare_subscriber(
                k.any_alive(),
                lambda s: self.inbox.put(
                    ("alive", (str(s.key_expr), s.kind == zenoh.SampleKind.PUT))
                ),
                history=True,
            )
        )
        queryable = self.session.declare_queryable(k.any_snapshot(), self._on_snapshot_query)
        core.start()
        token = self.session.liveliness().declare_token(k.alive("learner"))
        self.log.info("learner up: preset %s, run %s", core.settings.preset, k.run_id)
        # The first stats go out with the first frame: a watchdog then knows training began.
        t_stats = time.monotonic() - STATS_PERIOD_S
        steps_at_stats = 0
        try:
            while not stop.is_set() and not core.done:
                try:
                    kind, payload = self.inbox.get(timeout=0.2)
                except queue.Empty:
                    if core.gap:
                        core.idle()
                    now = time.monotonic()
                    # Idle after new steps (the schedule's end): their stats, the last
                    # detections among them, still go out.
                    if core.step != steps_at_stats and now - t_stats >= STATS_PERIOD_S:
                        self.out.put(core.stats((core.step - steps_at_stats) / (now - t_stats)))
                        t_stats, steps_at_stats = now, core.step
                    continue
                self._dispatch(kind, payload)
                now = time.monotonic()
                if now - t_stats >= STATS_PERIOD_S:
                    self.out.put(core.stats((core.step - steps_at_stats) / (now - t_stats)))
                    t_stats, steps_at_stats = now, core.step
        except DivergenceError as exc:
            # Keep the last good checkpoint: close() writes no half-learned (diverged) step.
            self.log.error("training diverged at step %d: %s; run stopped", core.step, exc)
            return 3
        finally:
            core.close()
            token.undeclare()
            queryable.undeclare()
            for s in subs:
                s.undeclare()
        return 0

    def _frames(self, index: int) -> Callable[[zenoh.Sample], None]:
        """The frame callback of training env ``index``: into the inbox with its index."""
        return lambda s: self.inbox.put(("frame", (index, s.payload.to_bytes())))

    def _dispatch(self, kind: str, payload: Any) -> None:
        core = self.core
        if kind == "frame":
            index, raw = payload
            key = self.keys.frame(core.envs[index].env_id)
            frame = try_decode(raw, Frame, key, core.rejects)
            if frame is not None:
                core.on_frame(index, frame, digest_of(raw))
        elif kind == "done":
            done = try_decode(payload, RunDone, self.keys.eval_done(), core.rejects)
            if done is not None:
                core.on_done(done)
        else:
            key, present = payload
            service = try_parse(self.keys.parse_alive, key, core.rejects)
            if service is not None:
                core.on_alive(service, present)

    def _on_snapshot_query(self, query: zenoh.Query) -> None:
        # Runs in a Zenoh thread: a dict lookup and a reply, nothing that blocks.
        try:
            version = self.keys.parse_snapshot(str(query.key_expr))
        except ValueError:
            self.core.rejects.reject(str(query.key_expr), "bad_key")
            query.reply_err(b"bad snapshot key")
            return
        payload = self.core.snapshot(version)
        if payload is None:
            query.reply_err(f"no snapshot version {version}".encode())
        else:
            query.reply(self.keys.snapshot(version), payload)


def main(argv: Sequence[str] | None = None) -> int:
    """``trackshift learner``: the learner service alone."""
    return run_service(
        "learner",
        "Train online on the training env's frames over Zenoh.",
        argv,
        resolve,
        LearnerNode,
    )
