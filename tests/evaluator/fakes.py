"""Stand-ins for the evaluator core's peers: a stub simulator serving eval envs, a learner's
snapshots, a clock the test moves, the training stream, and a rig that wires them to an
`EvaluatorCore`."""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from protocol.actions import N_ACTIONS
from protocol.keys import Keys
from protocol.messages import (
    Command,
    EnvControl,
    EnvControlReply,
    Frame,
    Message,
    PolicyAnnounce,
    PolicySnapshot,
    SubtaskEvent,
)
from services.common.schedule_facts import ScheduleFacts
from services.evaluator.core import EvaluatorCore
from services.evaluator.settings import EvaluatorSettings
from services.policy.snapshot import SNAPSHOT_FORMAT, pack_weights

LOG = logging.getLogger("test.evaluator.core")
KEYS = Keys("core")
IMAGE = np.zeros((5, 100, 3), dtype=np.uint8)
N_BINS = 5


class FakeClock:
    """A clock that moves only when the test says."""

    def __init__(self, now: float = 100.0) -> None:
        self.now = now

    def __call__(self) -> float:
        return self.now

    def advance(self, seconds: float) -> None:
        self.now += seconds


def announce(version: int, step: int, subtask: int, reason: str) -> PolicyAnnounce:
    return PolicyAnnounce(version=version, kind="qtable", step=step, subtask=subtask,
                          reason=reason)  # type: ignore[arg-type]  # fmt: skip


def qtable_snapshot(ann: PolicyAnnounce) -> PolicySnapshot:
    """A Q-table snapshot that is ``ann``'s, with Q-values of its own (seeded by the version,
    so each policy drives differently)."""
    q = np.random.default_rng(ann.version).uniform(-1.0, 1.0, size=(N_BINS, N_ACTIONS))
    meta = {"format": SNAPSHOT_FORMAT, "n_bins": N_BINS}
    weights = pack_weights({"q": q})
    return PolicySnapshot(version=ann.version, kind=ann.kind, step=ann.step, subtask=ann.subtask,
                          reason=ann.reason, metadata=meta, weights=weights)  # fmt: skip


def subtask_event(facts: ScheduleFacts, kind: str, index: int = -1) -> SubtaskEvent:
    """The training env's sub-task event as the simulator sends it: ``start`` or ``end`` of
    sub-task ``index``, or ``schedule_done``."""
    if kind == "schedule_done":
        index, at = facts.count - 1, facts.start_step(facts.count)
    else:
        at = facts.start_step(index + (kind == "end"))
    sub = facts.subtasks[index]
    return SubtaskEvent(env="train", kind=kind, index=index, track=sub.track,  # type: ignore[arg-type]
                        steps=sub.steps, overrides=dict(sub.overrides), at_step=at,
                        count=facts.count)  # fmt: skip


def feed_train_frame(core: EvaluatorCore, frame: Frame, started: set[int]) -> None:
    """Give ``core`` one training frame with the sub-task events the simulator sends around it:
    a start before a sub-task's first frame (``started`` remembers which began), an end after
    its last."""
    facts = core.settings.schedule
    assert facts is not None
    if frame.subtask not in started:
        started.add(frame.subtask)
        core.on_subtask_event(subtask_event(facts, "start", frame.subtask))
    core.on_frame("train", frame)
    if frame.subtask_end:
        core.on_subtask_event(subtask_event(facts, "end", frame.subtask))


@dataclass
class _EvalEnv:
    seq: int = 0
    step: int = 0
    episode: int = 0
    episode_step: int = 0
    phase: float = 0.0


@dataclass
class StubSimulator:
    """Answers env control as the simulator does and serves each open eval env's frames: a first
    frame on open, then one per command; every ``episode_len`` steps the line is lost and a
    reset frame follows at once (unanswered, as a final frame is).

    :param refuse: opens refused before the first one granted.
    :param episode_len: steps of an eval episode.
    :param seeded: the frames' deviations depend on the env's seed too (as a world's do), so
        envs opened with other seeds are driven differently.
    """

    refuse: int = 0
    episode_len: int = 6
    seeded: bool = False
    requests: list[EnvControl] = field(default_factory=list)
    pending: list[Frame] = field(default_factory=list)
    """Frames published and not yet delivered."""
    envs: dict[str, _EvalEnv] = field(default_factory=dict)
    replay_ok: bool = True

    def control(self, request: EnvControl) -> EnvControlReply:
        self.requests.append(request)
        if request.op == "open":
            if self.refuse > 0:
                self.refuse -= 1
                return EnvControlReply(env=request.env, ok=False, error="no room (stub)")
            env = self.envs[request.env] = _EvalEnv()
            if self.seeded:
                env.phase = float(request.seed % 1000)
            self._publish(request.env, env, 0.0, first=True)
        elif request.op == "close":
            self.envs.pop(request.env, None)
        elif request.op == "replay" and not self.replay_ok:
            return EnvControlReply(env=request.env, ok=False, error="journal gone (stub)")
        return EnvControlReply(env=request.env, ok=True, error="")

    def on_command(self, cmd: Command) -> None:
        env = self.envs.get(cmd.env)
        if env is None or cmd.frame_seq != env.seq - 1:
            return  # a closed env, or a stale command
        env.step += 1
        env.episode_step += 1
        reward = 0.05 * (cmd.action % 5) - 0.1
        lost = env.episode_step >= self.episode_len
        self._publish(cmd.env, env, reward, terminated=lost)
        if lost:
            env.episode += 1
            env.episode_step = 0
            self._publish(cmd.env, env, 0.0, first=True)

    def opened(self) -> list[EnvControl]:
        return [r for r in self.requests if r.op == "open"]

    def _publish(self, name: str, env: _EvalEnv, reward: float, **flags: bool) -> None:
        frame = Frame(env=name, seq=env.seq, step=env.step, subtask=0, episode=env.episode,
                      episode_step=env.episode_step, image=IMAGE, reward=reward,
                      terminated=flags.get("terminated", False), truncated=False,
                      first=flags.get("first", False), subtask_end=False,
                      deviation=50.0 + 45.0 * math.sin(env.seq + env.phase), pose=(0.0, 0.0, 0.0),
                      progress=0.0, sim_time=0.2 * env.step)  # fmt: skip
        self.pending.append(frame)
        env.seq += 1


@dataclass
class FakePeers:
    """The simulator's control answers (None: no simulator, no answer) and the learner's
    snapshots (``served``), each question recorded."""

    sim: StubSimulator | None = None
    served: dict[int, PolicySnapshot] = field(default_factory=dict)
    fetched: list[int] = field(default_factory=list)

    def control(self, request: EnvControl) -> EnvControlReply | None:
        return None if self.sim is None else self.sim.control(request)

    def snapshot(self, version: int) -> PolicySnapshot | None:
        self.fetched.append(version)
        return self.served.get(version)


class Rig:
    """An `EvaluatorCore` with a stub simulator and learner: what the core emits is recorded,
    and its commands go to the simulator, whose frames :meth:`pump` delivers.

    :param settings: the evaluator's settings.
    :param run_dir: the run directory (None: none).
    :param clock: the core's clock.
    :param sim: the stub simulator (None: one that grants every request).
    :param frame_time: seconds the clock moves before each eval frame is delivered.
    :param keys: the run's keys.
    :param core_args: more arguments of the core (``checkpoint_every``).
    """

    def __init__(
        self,
        settings: EvaluatorSettings,
        run_dir: Path | None = None,
        clock: FakeClock | None = None,
        sim: StubSimulator | None = None,
        frame_time: float = 0.0,
        keys: Keys | None = None,
        **core_args: Any,
    ) -> None:
        self.sim = sim if sim is not None else StubSimulator()
        self.peers = FakePeers(self.sim)
        self.clock = clock if clock is not None else FakeClock()
        self.frame_time = frame_time
        self.emitted: list[Message] = []
        self.core = EvaluatorCore(keys or KEYS, settings, run_dir, LOG, self._emit, self.peers,
                                  clock=self.clock, **core_args)  # fmt: skip

    def _emit(self, msg: Message) -> None:
        self.emitted.append(msg)
        if isinstance(msg, Command):
            self.sim.on_command(msg)

    def serve(self, ann: PolicyAnnounce) -> None:
        """Have the learner hold ``ann``'s snapshot and announce it."""
        self.peers.served[ann.version] = qtable_snapshot(ann)
        self.core.on_announce(ann)

    def pump(self, limit: int | None = None) -> None:
        """Deliver the simulator's frames (and so the commands they are answered with) until
        nothing is left to deliver, or ``limit`` frames.

        :param limit: the most frames to deliver (None: no limit).
        """
        while self.sim.pending and (limit is None or limit > 0):
            limit = None if limit is None else limit - 1
            frame = self.sim.pending.pop(0)
            self.clock.advance(self.frame_time)
            self.core.on_frame(frame.env, frame)

    def run_evaluations(self, turns: int = 1000) -> None:
        """The node's loop without the inbox: start the next evaluation and serve it, until
        the run is finished or nothing more starts."""
        for _ in range(turns):
            if self.core.finished:
                return
            self.core.start_next()
            if self.core.job is None:
                return
            self.pump()
        raise AssertionError("evaluations did not end")

    def of_type(self, kind: type[Any]) -> list[Any]:
        return [m for m in self.emitted if isinstance(m, kind)]
