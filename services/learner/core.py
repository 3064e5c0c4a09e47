"""The learner's driver: the one RL loop, for N training envs acted in at once (N = 1 is the
ordinary run). Transport-free: frames in, commands and policy announcements out through
``emit``; the simulator asked through ``peers``. The Zenoh node and the in-process runner both
drive it.

The loop, per round (the paper's order: observe, learn, act):

- **learn**: once every env has answered our last command with its step frame, the step frames
  are observed and learned from env by env in index order (one update per environment step);
  a sub-task's end then freezes the policy (a snapshot, announced).
- **act**: once every env holds a state to act on (its step frame, or after a final one the
  first frame of the episode the simulator began), the first frames reset their envs and every
  env's action is chosen (N > 1: one batched forward pass) and sent.

The envs run the same schedule with the same steps, so a sub-task ends in the same round in
every env; the order does not depend on when frames arrive, so a seeded run is repeatable bit
for bit. With ``act_first`` a round's commands are sent before its updates, which then overlap
the simulator's step; at an episode's or sub-task's end the round learns first, so the snapshot
follows the sub-task's last update. The observed transition's action is the one the frame says
the simulator applied (``Frame.applied_action``; on the realtime clock a held one when our
command came too late).

The agent's sub-task hooks follow ``boundaries``: the frames' sub-task fields ("announced"), a
shift detector fed each learned step's reward, loss and image luma ("detected": the agent's task
index counts the detections, kept with their steps in the checkpoint and the stats), or nothing
after task 0's start ("none"). The "subtask_end" snapshots stay at the frames' true sub-task ends
in every mode: they are what the evaluator scores.

With one env the driver checkpoints at the simulator's checkpoint steps and asks for a replay
when frames are missing; with several it does neither (the simulator cannot regenerate their
frames) and a restarted learner starts again.
"""

from __future__ import annotations

import logging
from collections import deque
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from protocol.codec import RejectCounter, encode, try_decode
from protocol.keys import Keys, train_env_id
from protocol.messages import (
    AnnounceReason,
    Command,
    EnvControl,
    Frame,
    LearnerStats,
    PolicyAnnounce,
    PolicySnapshot,
    RunDone,
)
from services.common import statefile
from services.common.config_file import CHECKPOINT_EVERY
from services.common.files import atomic_write_bytes
from services.common.ordering import InOrder
from services.common.peers import Emit, Peers
from services.common.runtime import write_service_stats
from services.learner.agents import make_agent
from services.learner.detectors import Detector, StepSignal, make_detector, mean_luma
from services.learner.detectors.windows import TwoWindowDetector
from services.learner.recognition import Recogniser
from services.learner.settings import LearnerSettings
from services.policy.observation import Observation

NEED_FIRST, NEED_STEP, READY = "first", "step", "ready"
MAX_STATS_DETECTIONS = 1000
"""Detections a ``LearnerStats`` message carries (the latest): a detector that fires far too
often must not outgrow the message; ``stats/learner.json`` lists them all."""


@dataclass
class TrainEnv:
    """The driver's view of one training env.

    :param env_id: its id (``train``, ``train-1``, ...).
    """

    env_id: str
    order: InOrder[Frame] = field(default_factory=InOrder)
    queue: deque[Frame] = field(default_factory=deque)
    """Frames taken in seq order, waiting for their stage."""
    need: str = NEED_FIRST
    """A first frame (at the start, after a final step frame), the step frame that answers our
    command, or nothing (ready to act)."""
    state_seq: int = -1
    """The seq of the frame whose state the env acts on next (the command's ``frame_seq``)."""
    command: Command | None = None
    """The last command sent; None after a final frame (nothing is answered)."""
    restart: bool = False
    """The next frame starts afresh whatever its kind (taken after a resync)."""
    episode_return: float = 0.0


class LearnerCore:
    """One learner attached to ``settings.train_envs`` training envs (see the module).

    :param keys: the run's keys (the checkpoint's run id).
    :param settings: the resolved learner settings.
    :param run_dir: where checkpoints and snapshots go (None: nowhere).
    :param log: the service's logger.
    :param emit: publishes a command, an announcement or stats.
    :param peers: asks the simulator for a replay.
    :param checkpoint_every: training steps between checkpoints (the simulator's period).
    :param rejects: where refused input is counted (shared with the node's decoding).
    """

    def __init__(
        self,
        keys: Keys,
        settings: LearnerSettings,
        run_dir: Path | None,
        log: logging.Logger,
        emit: Emit,
        peers: Peers,
        checkpoint_every: int = CHECKPOINT_EVERY,
        rejects: RejectCounter | None = None,
    ) -> None:
        self.keys = keys
        self.settings = settings
        self.run_dir = run_dir
        self.log = log
        self.emit = emit
        self.peers = peers
        self.checkpoint_every = checkpoint_every
        self.rejects = rejects if rejects is not None else RejectCounter()
        if settings.train_envs < 1:
            raise ValueError(f"train_envs: at least one env, got {settings.train_envs}")
        self.agent = make_agent(settings.config, settings.seed)
        self.envs = [TrainEnv(train_env_id(i)) for i in range(settings.train_envs)]
        self.act_first = settings.config.act_first
        if self.act_first and len(self.envs) > 1:
            self.agent.max_pending = len(self.envs)
        self.snapshots: dict[int, bytes] = {}
        """Encoded snapshots by version, as the snapshot queryable serves them."""
        self.announcements: dict[int, PolicyAnnounce] = {}
        self.version = -1
        self.subtask = -1
        self.last_seq = -1
        self.step = 0
        """Environment steps learned from (every env's)."""
        self.held_actions = 0
        """Steps whose applied action was not the one we commanded."""
        self.recent_returns: deque[float] = deque(maxlen=20)
        self.last_loss: float | None = None
        self.unlearned = 0
        """Transitions observed and not yet learned from (act first: learned after the send)."""
        self.ends_apart = 0
        """Rounds in which some envs ended a sub-task and others did not."""
        self.done = False
        self.next_periodic = self._periodic_after(0)
        """The step at which the next periodic snapshot is due (0: none are taken)."""
        config = settings.config
        self.boundaries = config.boundaries
        self.detector: Detector | None = (
            make_detector(config.detector, config.detector_settings)
            if self.boundaries == "detected"
            else None
        )
        self.recogniser = self._make_recogniser()
        self.task = -1
        """The agent's task index, as its hooks were told (announced: the frames' sub-task)."""
        self.detections: list[int] = []
        """The steps (``step`` after the transition) at which the detector fired."""
        self.signals: deque[tuple[int, float, float]] = deque()
        """(step, reward, luma) of the observed transitions not yet learned from (detected)."""

    @property
    def single(self) -> bool:
        """One training env: checkpointed and replayed."""
        return len(self.envs) == 1

    @property
    def mid_step(self) -> bool:
        """A transition observed and not yet learned from (no checkpoint may be taken)."""
        return self.unlearned > 0

    # -- start and end ------------------------------------------------------------------------
    def start(self) -> bool:
        """Resume from this run's checkpoint, or freeze the untrained policy (version 0).

        :returns: whether the run was resumed.
        :raises StateFileError: the checkpoint is unreadable, pickled, or not this run's.
        """
        resumed = self._resume()
        if not resumed:
            self._snapshot("initial")
        return resumed

    def close(self) -> None:
        """The end of this invocation: a last checkpoint (never of a half-learned step, which a
        diverged one always is: ``learn`` raised before it counted) and the stats file."""
        if not self.mid_step:
            self._checkpoint()
        if not self.single:
            self.log.info("%d envs: %d steps, %d held actions", len(self.envs), self.step,
                          self.held_actions)  # fmt: skip
        order_stats: dict[str, int] = {}
        for env in self.envs:
            for name, value in env.order.stats().items():
                order_stats[name] = order_stats.get(name, 0) + value
        write_service_stats(
            self.run_dir,
            "learner",
            self.rejects.as_dict(),
            self.log,
            steps=self.step,
            updates=self.agent.updates,
            held_actions=self.held_actions,
            boundaries=self.boundaries_stats(),
            **order_stats,
        )

    # -- frames -------------------------------------------------------------------------------
    def on_frame(self, index: int, frame: Frame, digest: bytes = b"") -> None:
        """A frame of training env ``index`` (its key's env): taken in seq order, learned from
        and acted on when its round is complete.

        :param digest: the payload's fingerprint (``ordering.digest_of``), for the check that a
            re-sent frame is the one taken; empty where nothing is re-sent.
        :raises DivergenceError: an update's loss is not finite (nothing of it is kept).
        """
        env = self.envs[index]
        key = self.keys.frame(env.env_id)
        if frame.env != env.env_id:
            self.rejects.reject(key, "env_mismatch")
            return
        verdict = env.order.offer(frame.seq, digest or None, final=frame.final)
        if verdict == "conflict":
            # Same seq as a frame already learned from, other content: not the simulator's.
            self.rejects.reject(key, "conflicting_duplicate")
            return
        if verdict == "duplicate":
            if env.need == NEED_STEP and frame.seq == env.state_seq and env.command is not None:
                self.emit(env.command)  # the simulator re-sent it: our command was lost or late
            return
        if verdict == "ahead":
            self.idle()
            return
        if verdict == "resynced":
            self.log.warning("went on at the simulator's frame %d of %s: the frames before it "
                             "are lost to this learner", frame.seq, env.env_id)  # fmt: skip
            env.queue.clear()
            env.need, env.restart = NEED_FIRST, True
        env.queue.append(frame)
        self._run_stages()

    def _run_stages(self) -> None:
        while True:
            if all(env.need == NEED_STEP for env in self.envs):
                for i in range(len(self.envs)):
                    self._drop_unexpected(i, first=True)
                if not all(env.queue for env in self.envs):
                    return
                self._learn_round([env.queue.popleft() for env in self.envs])
                continue
            for i, env in enumerate(self.envs):
                if env.need == NEED_FIRST:
                    if not env.restart:
                        self._drop_unexpected(i, first=False)
                    if not env.queue:
                        return
            self._act_round()

    def _drop_unexpected(self, index: int, *, first: bool) -> None:
        """Drop queued frames of the wrong kind: first frames where a step frame is due
        (``first``), or step frames where a first frame is due; counted."""
        env = self.envs[index]
        while env.queue and env.queue[0].first == first:
            env.queue.popleft()
            self.rejects.reject(self.keys.frame(env.env_id), "unexpected_frame")

    def _learn_round(self, frames: list[Frame]) -> None:
        """Learn from every env's step frame, env by env; a sub-task's end after all of them.

        With ``act_first`` and no env at an episode's or sub-task's end the transitions are only
        observed here, and learned from (in env order) once the round's commands are sent."""
        later = self.act_first and not any(f.final or f.subtask_end for f in frames)
        for index, (env, frame) in enumerate(zip(self.envs, frames, strict=True)):
            self.last_seq = max(self.last_seq, frame.seq)
            env.state_seq = frame.seq
            env.need = NEED_FIRST if frame.final else READY
            self.agent.use_env(index)
            assert env.command is not None  # a step frame answers a command
            action = env.command.action
            if frame.applied_action is not None:
                if frame.applied_action != action:
                    self.held_actions += 1
                action = frame.applied_action
            obs = Observation(frame.image, frame.deviation)
            self.agent.observe(action, frame.reward, obs, frame.terminated, frame.truncated)
            self.unlearned += 1
            self.step += 1
            if self.detector is not None:
                self.signals.append((self.step, frame.reward, mean_luma(frame.image)))
            env.episode_return += frame.reward
            if not later:
                self._learn()
            if frame.final:
                self.recent_returns.append(env.episode_return)
                env.command = None
        ends = [frame.subtask_end for frame in frames]
        if any(ends):
            if not all(ends):
                self.ends_apart += 1
                ended = [i for i, e in enumerate(ends) if e]
                self.log.error("round at step %d: only envs %s ended sub-task %d", self.step,
                               ended, frames[0].subtask)  # fmt: skip
            if self.boundaries == "announced":
                self.agent.on_subtask_end(frames[0].subtask)
            self._snapshot("subtask_end")
            self._checkpoint()
        if all(frame.final for frame in frames):
            self._maybe_checkpoint()

    def _act_round(self) -> None:
        """Reset the envs that begin an episode, then act in every env and send the commands
        (act first: then learn the round's transitions while the simulator steps)."""
        starting = False
        for index, env in enumerate(self.envs):
            if env.need != NEED_FIRST:
                continue
            frame = env.queue.popleft()
            starting = True
            self.last_seq = max(self.last_seq, frame.seq)
            env.state_seq, env.restart = frame.seq, False
            if frame.subtask != self.subtask:
                self.subtask = frame.subtask
                if self.boundaries == "announced":
                    self.task = frame.subtask
                    self.agent.on_subtask_start(frame.subtask)
                elif self.task < 0:  # detected or none: task 0 starts with the stream
                    self.task = 0
                    self.agent.on_subtask_start(0)
            self.agent.use_env(index)
            self.agent.reset(Observation(frame.image, frame.deviation))
            env.episode_return = 0.0
        # One env acts as a single-env learner always has (the same random draws).
        n = len(self.envs)
        actions = [self.agent.act()] if n == 1 else self.agent.act_batch(range(n))
        for env, action in zip(self.envs, actions, strict=True):
            env.command = Command.of(env.env_id, env.state_seq, action, max(self.version, 0))
            env.need = NEED_STEP
        if self.unlearned:  # act first: the updates run while the simulator steps
            self._send_commands()
            while self.unlearned:
                self._learn()
            self._maybe_checkpoint(starting)
        else:
            self._maybe_checkpoint(starting)
            self._send_commands()

    def _send_commands(self) -> None:
        for env in self.envs:
            assert env.command is not None
            self.emit(env.command)

    def _learn(self) -> None:
        """The updates of the oldest transition observed (may raise DivergenceError)."""
        metrics = self.agent.learn()
        self.unlearned -= 1
        loss = metrics.get("loss")
        if loss is not None:
            self.last_loss = float(loss)
        if self.detector is not None:
            self._detect(metrics)
        if not self.unlearned and self.next_periodic and self.step >= self.next_periodic:
            # Right after the update that reached the period, before any checkpoint of that
            # step: a resumed learner has then always taken the snapshots up to its step.
            self.next_periodic = self._periodic_after(self.step)
            self._snapshot("periodic")

    def _detect(self, metrics: dict[str, float]) -> None:
        """Feed the detector the transition just learned from; on a detection end the agent's
        task and start the next (mid-episode: the detector knows no episodes)."""
        assert self.detector is not None
        step, reward, luma = self.signals.popleft()
        loss = metrics.get("loss")
        if loss is None and "td_error" in metrics:  # a Q-table's: its size is the loss
            loss = abs(metrics["td_error"])
        signal = StepSignal(reward, None if loss is None else float(loss), luma)
        if self.detector.update(signal):
            self.detections.append(step)
            self.log.info("shift detected at step %d: task %d begins", step, self.task + 1)
            self.agent.on_subtask_end(self.task)
            self.task += 1
            self.agent.on_subtask_start(self.task)
            if self.recogniser is not None:
                self.recogniser.started(self.task)
        if self.recogniser is not None:
            decided = self.recogniser.check(step)
            if decided is not None:
                task, earlier = decided
                if earlier is None:
                    self.log.info("task %d at step %d: a setting not seen before", task, step)
                else:
                    self.log.info("task %d at step %d: a return to task %d", task, step, earlier)
                    self.agent.on_subtask_revisit(task, earlier)

    def _make_recogniser(self) -> Recogniser | None:
        """The recogniser of ``[learner] recognise`` (its config checked: a two-window
        detector), else None."""
        if not self.settings.config.recognise:
            return None
        assert isinstance(self.detector, TwoWindowDetector)
        return Recogniser(self.detector)

    def _periodic_after(self, step: int) -> int:
        """The first multiple of ``snapshot_period`` after ``step``; 0 when the period is 0."""
        period = self.settings.config.snapshot_period
        return (step // period + 1) * period if period else 0

    def _maybe_checkpoint(self, starting: bool = False) -> None:
        # At the same training steps as the simulator's checkpoints, so that its journal
        # still holds every frame after ours when we restart; never on an episode's first frame.
        if not starting and self.step % self.checkpoint_every == 0:
            self._checkpoint()

    # -- other messages -----------------------------------------------------------------------
    def on_done(self, done: RunDone) -> None:
        """The run's end, believed only once we have learned from the schedule's last frame: a
        ``RunDone`` before that cannot be the evaluator's (it waits for our last policy)."""
        del done  # its content is not needed: that it came, and when
        total = self.settings.total_steps
        if total is not None and (self.step < total or self.mid_step):
            self.rejects.reject(self.keys.eval_done(), "premature_done")
            self.log.warning("RunDone at step %d of %d refused: the schedule is not done",
                             self.step, total)  # fmt: skip
            return
        self.done = True

    def on_alive(self, service: str, present: bool) -> None:
        """A service's presence changed: a (re)started evaluator missed our announcements, so
        they are made again."""
        if service == "evaluator" and present:
            for version in sorted(self.announcements):
                self.emit(self.announcements[version])
        elif service == "simulator":
            self.log.info("simulator %s", "present" if present else "gone: waiting for it")

    def snapshot(self, version: int) -> bytes | None:
        """The encoded snapshot of ``version`` (what the snapshot queryable answers), or None."""
        return self.snapshots.get(version)

    def idle(self) -> None:
        """Nothing came for a while, or a frame came ahead: with frames missing, ask the
        simulator to publish them again from the first missing one (one env only)."""
        env = self.envs[0]
        if not self.single or not env.order.gap or not env.order.should_ask():
            return
        request = EnvControl(op="replay", env=env.env_id, track="", overrides={}, seed=0,
                             from_seq=env.order.next_seq)  # fmt: skip
        answer = self.peers.control(request)
        if answer is None:
            return
        if answer.ok:
            env.order.filled()  # the frames come in order now
        else:
            # Nothing can bring those frames back: go on at the simulator's pending frame,
            # which it re-sends until answered (not exact).
            self.log.error("the simulator cannot replay from seq %d: %s; going on at its "
                           "next pending frame", env.order.next_seq, answer.error)  # fmt: skip
            env.order.resync()

    @property
    def gap(self) -> bool:
        """Frames are missing before ones seen (the node then calls :meth:`idle`)."""
        return any(env.order.gap for env in self.envs)

    def stats(self, rate: float) -> LearnerStats:
        """The periodic statistics, with ``rate`` steps per second as the caller measured."""
        return LearnerStats(
            step=self.step,
            subtask=max(self.subtask, 0),
            episode=len(self.recent_returns),
            epsilon=float(self.agent.epsilon),
            loss=self.last_loss,
            steps_per_s=float(rate),
            updates=self.agent.updates,
            recent_returns=list(self.recent_returns),
            rejected=self.rejects.as_dict(),
            detections=self.detections[-MAX_STATS_DETECTIONS:],
            revisits=None
            if self.recogniser is None
            else [list(r) for r in self.recogniser.revisits[-MAX_STATS_DETECTIONS:]],
        )

    def boundaries_stats(self) -> dict[str, Any]:
        """What drove the agent's hooks, for ``stats/learner.json``: the mode, the detector, the
        agent's task index, every detection's step (with the signals it refused) and, when it
        recognises tasks, the returns it found."""
        d = self.detector
        stats: dict[str, Any] = {
            "mode": self.boundaries,
            "detector": None if d is None else d.name,
            "task": self.task,
            "detected_steps": list(self.detections),
            "rejected_signals": 0 if d is None else d.rejected,
        }
        if self.recogniser is not None:  # [step, task, earlier task] of each recognised return
            stats["revisits"] = [list(r) for r in self.recogniser.revisits]
        return stats

    # -- snapshots and checkpoints ------------------------------------------------------------
    def _snapshot(self, reason: AnnounceReason) -> None:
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
        announcement = announcement_of(msg)
        self.announcements[self.version] = announcement
        self.emit(announcement)
        self.log.info("policy v%d (%s) at step %d", self.version, reason, self.step)

    _FIELDS: tuple[tuple[str, type | tuple[type, ...]], ...] = (
        ("step", int), ("version", int), ("subtask", int), ("last_seq", int),
        ("held_actions", int), ("last_loss", (float, type(None))),
    )  # fmt: skip
    """The driver's own counters in a checkpoint, with the types a resume accepts."""

    def _fingerprint(self) -> dict[str, str]:
        """What a checkpoint must have been made for: this run and this preset."""
        return {"run_id": self.keys.run_id, "preset": self.settings.preset}

    def _checkpoint(self) -> None:
        if self.run_dir is None or not self.single:
            return
        env = self.envs[0]
        driver: dict[str, Any] = {name: getattr(self, name) for name, _ in self._FIELDS}
        driver["recent_returns"] = list(self.recent_returns)
        driver["episode_return"] = env.episode_return
        c = env.command
        driver["command"] = None if c is None else [c.frame_seq, c.action, c.policy_version]
        driver["boundaries"] = {
            "task": self.task,
            "detections": list(self.detections),
            "detector": None if self.detector is None else self.detector.state_dict(),
            "recognition": None if self.recogniser is None else self.recogniser.state_dict(),
        }
        state = {"run": self._fingerprint(), "driver": driver, "agent": self.agent.state_dict()}
        statefile.save(self.run_dir / statefile.LEARNER_FILE, "learner", state)

    def _resume(self) -> bool:
        if self.run_dir is None:
            return False
        legacy = self.run_dir / statefile.LEGACY_FILES["learner"]
        if legacy.exists():
            statefile.refuse_legacy(legacy)
        path = self.run_dir / statefile.LEARNER_FILE
        if not path.exists():
            return False
        if not self.single:
            self.log.warning("train_envs > 1 does not resume: ignoring the checkpoint, "
                             "learning from scratch")  # fmt: skip
            return False
        self._restore(statefile.load(path, "learner"), statefile.label_of(path))
        for snap in sorted((self.run_dir / "snapshots").glob("v*.snap")):
            payload = snap.read_bytes()
            msg = try_decode(payload, PolicySnapshot, str(snap), self.rejects)
            if msg is not None:
                self.snapshots[msg.version] = payload
                self.announcements[msg.version] = announcement_of(msg)
        self.log.info("resumed from the checkpoint at step %d (frame %d, policy v%d)",
                      self.step, self.last_seq, self.version)  # fmt: skip
        return True

    def _restore(self, state: Any, label: str) -> None:
        """Take the driver's counters and the agent's state from a checkpoint's tree.

        :raises StateFileError: it is malformed or was made for another run, preset, algorithm
            or network.
        """
        expect = statefile.expect
        try:
            statefile.expect_dict(state, ("run", "driver", "agent"), "checkpoint")
            names = ("recent_returns", "episode_return", "command")
            driver = statefile.expect_dict(state["driver"], names, "driver")
            values = {n: expect(driver.get(n), k, n) for n, k in self._FIELDS}
            returns = expect(driver["recent_returns"], list, "driver.recent_returns")
            for r in returns:
                expect(r, float, "driver.recent_returns[]")
            episode_return = expect(driver["episode_return"], float, "driver.episode_return")
            raw = expect(driver["command"], (list, type(None)), "driver.command")
            command = None if raw is None else Command.of(self.envs[0].env_id, *raw)
            task, detections, detector, recognition = self._boundaries_of(driver)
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
        self.task, self.detections = task, detections
        if self.detector is not None and detector is not None:
            self.detector.load_state_dict(detector)
        if self.recogniser is not None and recognition is not None:
            self.recogniser.load_state_dict(recognition)
        self.next_periodic = self._periodic_after(self.step)
        self.recent_returns.clear()
        self.recent_returns.extend(returns)
        env = self.envs[0]
        env.episode_return, env.command = episode_return, command
        env.order.next_seq = self.last_seq + 1
        # Acted on frame last_seq (its answer is due) or ended an episode there (a first frame).
        env.need = NEED_STEP if command is not None else NEED_FIRST
        env.state_seq = self.last_seq

    def _boundaries_of(self, driver: dict[str, Any]) -> tuple[int, list[int], Any, Any]:
        """The task index, detections, detector state and recognition state of a checkpoint's
        driver (a checkpoint from before them: task = the sub-task, none detected; its agent's
        config then tells whether it may be resumed).

        :raises ValueError: malformed, or a detector's state missing where one detects.
        """
        expect = statefile.expect
        raw = driver.get("boundaries")
        if raw is None:
            return expect(driver.get("subtask"), int, "driver.subtask"), [], None, None
        b = statefile.expect_dict(raw, ("task", "detections", "detector"), "driver.boundaries")
        task = expect(b["task"], int, "driver.boundaries.task")
        detections = expect(b["detections"], list, "driver.boundaries.detections")
        for d in detections:
            expect(d, int, "driver.boundaries.detections[]")
        detector = expect(b["detector"], (dict, type(None)), "driver.boundaries.detector")
        if detector is None and self.detector is not None:
            raise ValueError("driver.boundaries.detector: none saved, and this learner detects")
        if detector is not None and self.detector is not None:
            # checked here, on a probe: a bad state refuses the file before anything is set
            probe = make_detector(self.settings.config.detector,
                                  self.settings.config.detector_settings)  # fmt: skip
            probe.load_state_dict(detector)
        recognition = b.get("recognition")  # absent from the checkpoints of older builds
        if (recognition is None) != (self.recogniser is None):
            did = "did not" if recognition is None else "did"
            raise ValueError(f"driver.boundaries.recognition: a learner that {did} recognise "
                             "tasks saved it")  # fmt: skip
        if recognition is not None and self.recogniser is not None:
            expect(recognition, dict, "driver.boundaries.recognition")
            Recogniser(self.recogniser.detector).load_state_dict(recognition)  # a probe
        return task, list(detections), detector, recognition


def announcement_of(snap: PolicySnapshot) -> PolicyAnnounce:
    """The announcement of a snapshot: its identity without its weights."""
    return PolicyAnnounce(
        version=snap.version,
        kind=snap.kind,
        step=snap.step,
        subtask=snap.subtask,
        reason=snap.reason,
    )
