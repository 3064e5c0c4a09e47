"""The learner service: acts on the training env's frames, trains online, serves snapshots.

Zenoh I/O only; the learning is in the agent (:mod:`services.learner.agents`). Callbacks never
block: they push into one queue that the main loop drains, so frames are handled in order. Per
frame the agent observes, learns and acts (the paper's order), or with ``act_first`` observes,
acts, publishes the command and learns while the simulator steps. The observed transition's
action is the one the frame says the simulator applied (``Frame.applied_action``; on the realtime
clock a held one when our command came too late), else the one we commanded.
"""

from __future__ import annotations

import logging
import queue
import time
from collections import deque
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import zenoh

from protocol.actions import ACTIONS
from protocol.codec import RejectCounter, encode, try_decode
from protocol.keys import TRAIN_ENV, Keys
from protocol.messages import (
    Command,
    EnvControl,
    EnvControlReply,
    Frame,
    LearnerStats,
    PolicyAnnounce,
    PolicySnapshot,
    RunDone,
)
from protocol.session import publisher
from services.common import statefile
from services.common.config_file import CHECKPOINT_EVERY
from services.common.ordering import InOrder, digest_of
from services.common.runtime import (
    atomic_write_bytes,
    run_service,
    write_service_stats,
)
from services.learner.agents import make_agent
from services.learner.dqn import DivergenceError
from services.learner.settings import LearnerSettings, resolve
from services.policy.observation import Observation

ENV = TRAIN_ENV
STATS_PERIOD_S = 0.5


class LearnerNode:
    """One learner attached to the run's training env.

    :param session: an open Zenoh session (closed by the caller).
    :param keys: the run's keys.
    :param settings: the resolved learner settings.
    :param run_dir: where checkpoints and snapshots go (None: nowhere).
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
        self.settings = settings
        self.run_dir = run_dir
        self.log = log
        self.rejects = RejectCounter()
        self.inbox: queue.Queue[tuple[str, Any]] = queue.Queue()
        self.agent = make_agent(settings.config, settings.seed)
        self.snapshots: dict[int, bytes] = {}
        self.announcements: dict[int, PolicyAnnounce] = {}
        self.order: InOrder[Frame] = InOrder()
        self.checkpoint_every = checkpoint_every
        self.version = -1
        self.subtask = -1
        self.last_seq = -1
        self.last_command: bytes | None = None
        self.cmd_pub: Any = None  # the training env's command publisher (_frame_subscribers)
        self.frame_key = keys.frame(ENV)
        self.prev_action: int | None = None
        self.held_actions = 0  # steps whose applied action was not the one we commanded
        self.step = 0
        self.updates = 0
        self.episode_return = 0.0
        self.recent_returns: deque[float] = deque(maxlen=20)
        self.last_loss: float | None = None
        self.done = False
        self.act_first = settings.config.act_first
        self.mid_step = False  # a transition observed and not yet learned from

    # -- wiring -----------------------------------------------------------------------------
    def run(self, stop: Any) -> int:
        k = self.keys
        self.announce_pub = publisher(self.session, k.policy_announce())
        stats_pub = publisher(self.session, k.stats())
        subs = self._frame_subscribers()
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
        resumed = self._resume()
        if not resumed:
            self._snapshot("initial")
        token = self.session.liveliness().declare_token(k.alive("learner"))
        self.log.info("learner up: preset %s, run %s", self.settings.preset, k.run_id)
        t_stats = time.monotonic()
        steps_at_stats = 0
        diverged = False
        try:
            while not stop.is_set() and not self.done:
                try:
                    kind, payload = self.inbox.get(timeout=0.2)
                except queue.Empty:
                    if self.order.gap:
                        self._request_replay()
                    continue
                if kind == "done":
                    self._on_done(payload)
                    continue
                if kind == "alive":
                    self._on_alive(*payload)
                    continue
                self._on_frame_message(payload)
                now = time.monotonic()
                if now - t_stats >= STATS_PERIOD_S:
                    rate = (self.step - steps_at_stats) / (now - t_stats)
                    stats_pub.put(encode(self._stats(rate)))
                    t_stats, steps_at_stats = now, self.step
        except DivergenceError as exc:
            # Keep the last good checkpoint: the diverged state is not written anywhere.
            diverged = True
            self.log.error("training diverged at step %d: %s; run stopped", self.step, exc)
            return 3
        finally:
            if not diverged and not self.mid_step:  # never a half-learned step
                self._checkpoint()
            self._write_stats()
            token.undeclare()
            queryable.undeclare()
            for s in subs:
                s.undeclare()
        return 0

    # -- the step ---------------------------------------------------------------------------
    def _frame_subscribers(self) -> list[Any]:
        """Subscribe to the frames this node acts on (the training env) and open its command
        publisher."""
        self.cmd_pub = publisher(self.session, self.keys.cmd(ENV))
        return [
            self.session.declare_subscriber(
                self.frame_key, lambda s: self.inbox.put(("frame", s.payload.to_bytes()))
            )
        ]

    def _on_frame_message(self, payload: Any) -> None:
        """A frame's bytes from the inbox: decoded, put in seq order and acted on."""
        frame = try_decode(payload, Frame, self.frame_key, self.rejects)
        if frame is None:
            return
        verdict = self.order.offer(frame.seq, digest_of(payload), final=frame.final)
        if verdict == "conflict":
            # Same seq as a frame already learned from, other content: not the simulator's.
            self.rejects.reject(self.frame_key, "conflicting_duplicate")
        elif verdict == "duplicate":
            if frame.seq == self.last_seq and self.last_command is not None:
                # The simulator re-sent a frame: our command was lost or late; same again.
                self.cmd_pub.put(self.last_command)
        elif verdict == "ahead":
            self._request_replay()
        else:
            if verdict == "resynced":
                self.log.warning("went on at the simulator's frame %d: the frames before it "
                                 "are lost to this learner", frame.seq)  # fmt: skip
            self._on_frame(frame, self.cmd_pub.put)

    def _on_frame(self, frame: Frame, send: Callable[[bytes], None]) -> None:
        """Learn from the next frame in seq order and ``send`` the command it asks for.

        The paper's order learns from the frame's transition, then acts. With ``act_first`` the
        command is chosen and sent before the updates, which then overlap the simulator's step;
        a final frame (no command) and a sub-task's last frame are learned from at once, so the
        snapshot follows the sub-task's last update. Checkpoints come after the frame's updates.
        """
        self.last_seq = frame.seq
        if frame.subtask != self.subtask:
            self.subtask = frame.subtask
            self.agent.on_subtask_start(frame.subtask)
        obs = Observation(frame.image, frame.deviation)
        final = frame.terminated or frame.truncated
        if frame.first or self.prev_action is None:
            self.agent.reset(obs)
            self.episode_return = 0.0
        else:
            # The transition's action is the one the simulator applied: on the realtime clock
            # a late or lost command leaves the previous action held. Unknown (a sender from
            # before the field): the one we commanded, exact in lockstep.
            action = self.prev_action
            if frame.applied_action is not None:
                if frame.applied_action != action:
                    self.held_actions += 1
                action = frame.applied_action
            self.agent.observe(action, frame.reward, obs, frame.terminated, frame.truncated)
            self.mid_step = True
            self.step += 1
            self.updates += 1
            self.episode_return += frame.reward
            if final or frame.subtask_end or not self.act_first:
                self._learn()
        if final:
            self.recent_returns.append(self.episode_return)
        if frame.subtask_end:
            self.agent.on_subtask_end(frame.subtask)
            self._snapshot("subtask_end")
            self._checkpoint()
        if final:
            self.prev_action = None
            self.last_command = None
            self._maybe_checkpoint(frame)
            return
        action = self.agent.act()
        self.prev_action = action
        left, right = ACTIONS[action]
        self.last_command = encode(
            Command(
                env=ENV,
                frame_seq=frame.seq,
                action=action,
                left=left,
                right=right,
                policy_version=max(self.version, 0),
            )
        )
        if self.mid_step:  # act first: the updates run while the simulator steps
            send(self.last_command)
            self._learn()
            self._maybe_checkpoint(frame)
        else:
            self._maybe_checkpoint(frame)
            send(self.last_command)

    def _learn(self) -> None:
        """The updates of the transition the agent observed last (may raise DivergenceError)."""
        metrics = self.agent.learn()
        self.mid_step = False
        loss = metrics.get("loss")
        if loss is not None:
            self.last_loss = float(loss)

    def _maybe_checkpoint(self, frame: Frame) -> None:
        # At the same training steps as the simulator's checkpoints, so that its journal
        # still holds every frame after ours when we restart.
        if not frame.first and self.step % self.checkpoint_every == 0:
            self._checkpoint()

    # -- snapshots, checkpoints, stats ------------------------------------------------------
    def _snapshot(self, reason: str) -> None:
        self.version += 1
        data = self.agent.snapshot()
        msg = PolicySnapshot(
            version=self.version,
            kind=data.kind,
            step=self.step,
            subtask=self.subtask,
            reason=reason,
            metadata=data.metadata,
            weights=data.weights,
        )
        payload = encode(msg)
        self.snapshots[self.version] = payload
        if self.run_dir is not None:
            atomic_write_bytes(self.run_dir / "snapshots" / f"v{self.version:05d}.snap", payload)
        announcement = self._announcement(msg)
        self.announcements[self.version] = announcement
        self.announce_pub.put(encode(announcement))
        self.log.info("policy v%d (%s) at step %d", self.version, reason, self.step)

    @staticmethod
    def _announcement(snap: PolicySnapshot) -> PolicyAnnounce:
        return PolicyAnnounce(
            version=snap.version,
            kind=snap.kind,
            step=snap.step,
            subtask=snap.subtask,
            reason=snap.reason,
        )

    def _on_snapshot_query(self, query: zenoh.Query) -> None:
        # Runs in a Zenoh thread: a dict lookup and a reply, nothing that blocks.
        try:
            version = self.keys.parse_snapshot(str(query.key_expr))
        except ValueError:
            self.rejects.reject(str(query.key_expr), "bad_key")
            query.reply_err(b"bad snapshot key")
            return
        payload = self.snapshots.get(version)
        if payload is None:
            query.reply_err(f"no snapshot version {version}".encode())
        else:
            query.reply(self.keys.snapshot(version), payload)

    _NODE_FIELDS: tuple[tuple[str, type | tuple[type, ...]], ...] = (
        ("step", int), ("updates", int), ("version", int), ("subtask", int), ("last_seq", int),
        ("last_command", (bytes, type(None))), ("prev_action", (int, type(None))),
        ("held_actions", int), ("episode_return", float), ("last_loss", (float, type(None))),
    )  # fmt: skip
    """The node's own counters in a checkpoint, with the types a resume accepts."""

    def _fingerprint(self) -> dict[str, str]:
        """What a checkpoint must have been made for: this run and this preset."""
        return {"run_id": self.keys.run_id, "preset": self.settings.preset}

    def _checkpoint(self) -> None:
        if self.run_dir is None:
            return
        node = {name: getattr(self, name) for name, _ in self._NODE_FIELDS}
        node["recent_returns"] = list(self.recent_returns)
        state = {"run": self._fingerprint(), "node": node, "agent": self.agent.state_dict()}
        statefile.save(self.run_dir / statefile.LEARNER_FILE, "learner", state)

    def _resume(self) -> bool:
        """Load the last checkpoint and the stored snapshots, if this run has them.

        :raises StateFileError: the checkpoint is unreadable, pickled, or not this run's.
        """
        if self.run_dir is None:
            return False
        legacy = self.run_dir / statefile.LEGACY_FILES["learner"]
        if legacy.exists():
            statefile.refuse_legacy(legacy)
        path = self.run_dir / statefile.LEARNER_FILE
        if not path.exists():
            return False
        self._restore(statefile.load(path, "learner"), statefile.label_of(path))
        self.order.next_seq = self.last_seq + 1
        for snap in sorted((self.run_dir / "snapshots").glob("v*.snap")):
            payload = snap.read_bytes()
            msg = try_decode(payload, PolicySnapshot, str(snap), self.rejects)
            if msg is not None:
                self.snapshots[msg.version] = payload
                self.announcements[msg.version] = self._announcement(msg)
        self.log.info(
            "resumed from the checkpoint at step %d (frame %d, policy v%d)",
            self.step,
            self.last_seq,
            self.version,
        )
        return True

    def _restore(self, state: Any, label: str) -> None:
        """Take the node's counters and the agent's state from a checkpoint's tree.

        :raises StateFileError: it is malformed or was made for another run, preset, algorithm
            or network.
        """
        try:
            statefile.expect_dict(state, ("run", "node", "agent"), "checkpoint")
            node = statefile.expect_dict(state["node"], ("recent_returns",), "node")
            values = {n: statefile.expect(node.get(n), k, n) for n, k in self._NODE_FIELDS}
            returns = statefile.expect(node["recent_returns"], list, "node.recent_returns")
            for r in returns:
                statefile.expect(r, float, "node.recent_returns[]")
        except statefile.RESTORE_ERRORS as exc:
            raise statefile.refuse(label, f"not a learner checkpoint ({exc})") from None
        if state["run"] != self._fingerprint():
            raise statefile.refuse(label, f"made for another run ({state['run']}, this is "
                                          f"{self._fingerprint()})")  # fmt: skip
        try:
            self.agent.load_state_dict(state["agent"])
        except statefile.RESTORE_ERRORS as exc:
            raise statefile.refuse(label, f"does not match this learner ({exc!r})") from None
        for name, value in values.items():
            setattr(self, name, value)
        self.recent_returns.clear()
        self.recent_returns.extend(returns)

    def _request_replay(self) -> None:
        """Frames are missing before the ones held (we or the simulator restarted): ask the
        simulator to publish them again from the first missing one (``InOrder.should_ask``)."""
        if not self.order.should_ask():
            return
        request = EnvControl(op="replay", env=ENV, track="", overrides={}, seed=0,
                             from_seq=self.order.next_seq)  # fmt: skip
        key = self.keys.control()
        for reply in self.session.get(key, payload=encode(request), timeout=5.0):
            if reply.ok is None:
                continue
            answer = try_decode(reply.ok.payload.to_bytes(), EnvControlReply, key, self.rejects)
            if answer is None:
                continue
            if answer.ok:
                self.order.filled()  # the frames come in order now
            else:
                # Nothing can bring those frames back: go on at the simulator's pending frame,
                # which it re-sends until answered (not exact).
                self.log.error("the simulator cannot replay from seq %d: %s; going on at its "
                               "next pending frame", self.order.next_seq, answer.error)  # fmt: skip
                self.order.resync()
            return

    def _on_done(self, payload: bytes) -> None:
        """The run's end, believed only once we have learned from the schedule's last frame: a
        ``RunDone`` before that cannot be the evaluator's (it waits for our last policy)."""
        key = self.keys.eval_done()
        if try_decode(payload, RunDone, key, self.rejects) is None:
            return
        total = self.settings.total_steps
        if total is not None and (self.step < total or self.mid_step):
            self.rejects.reject(key, "premature_done")
            self.log.warning("RunDone at step %d of %d refused: the schedule is not done",
                             self.step, total)  # fmt: skip
            return
        self.done = True

    def _on_alive(self, key: str, present: bool) -> None:
        try:
            service = self.keys.parse_alive(key)
        except ValueError:
            self.rejects.reject(key, "bad_key")
            return
        if service == "evaluator" and present:
            # A (re)started evaluator missed our announcements: make them again.
            for version in sorted(self.announcements):
                self.announce_pub.put(encode(self.announcements[version]))
        elif service == "simulator":
            self.log.info("simulator %s", "present" if present else "gone: waiting for it")

    def _stats(self, rate: float) -> LearnerStats:
        return LearnerStats(
            step=self.step,
            subtask=max(self.subtask, 0),
            episode=len(self.recent_returns),
            epsilon=float(self.agent.epsilon),
            loss=self.last_loss,
            steps_per_s=float(rate),
            updates=self.updates,
            recent_returns=list(self.recent_returns),
            rejected=self.rejects.as_dict(),
        )

    def _write_stats(self) -> None:
        write_service_stats(
            self.run_dir,
            "learner",
            self.rejects.as_dict(),
            self.log,
            steps=self.step,
            updates=self.updates,
            held_actions=self.held_actions,
            **self.order.stats(),
        )


def main(argv: Sequence[str] | None = None) -> int:
    """``trackshift learner``: the learner service alone."""
    return run_service(
        "learner",
        "Train online on the training env's frames over Zenoh.",
        argv,
        resolve,
        make_node,
    )


def make_node(
    session: zenoh.Session, keys: Keys, settings: LearnerSettings, *rest: Any
) -> LearnerNode:
    """The node for the settings: one training env, or several acted in at once (``rest``:
    run_dir, log and checkpoint period, as :class:`LearnerNode` takes them)."""
    node_class = LearnerNode
    if settings.train_envs > 1:
        from services.learner.vector_node import VectorLearnerNode

        node_class = VectorLearnerNode
    return node_class(session, keys, settings, *rest)
