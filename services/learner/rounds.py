"""Rounds of a learner acting in several training envs at once, in lockstep.

Pure logic (no Zenoh): which frames to learn from and when to act, in an order that does not
depend on when the envs' frames arrive, so a seeded run with N envs is repeatable bit for bit.

A round has two stages. **Learn**: once every env has answered our last command with its step
frame, the step frames are learned from env by env in index order. **Act**: once every env holds
a state to act on (its step frame, or, after a final one, the first frame of the episode the
simulator began), the first frames reset their envs and the actions of all envs are chosen at once
(one batched forward pass) and sent. The envs run the same schedule with the same steps, so a
sub-task ends in the same round in every env; after the schedule's last round no first frames
come, and the learner waits for the run's end.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass, field
from typing import Literal

from protocol.messages import Frame
from services.common.ordering import InOrder

NEED_FIRST, NEED_STEP, READY = "first", "step", "ready"


@dataclass(frozen=True)
class Stage:
    """What to do next: learn from each env's step frame, or reset on first frames and act."""

    kind: Literal["learn", "act"]
    frames: list[tuple[int, Frame]]
    """(env index, frame) in env order: every env's step frame (learn), or the first frames of
    the envs that begin an episode (act; the other envs act on their step frame's state)."""


@dataclass
class Rounds:
    """The round bookkeeping of ``n`` training envs.

    :param n: the number of envs (indices 0 .. n - 1).
    """

    n: int
    orders: list[InOrder[Frame]] = field(init=False)
    queues: list[deque[Frame]] = field(init=False)
    need: list[str] = field(init=False)
    """Per env: a first frame (at the start, after a final step frame), the step frame that
    answers our command, or nothing (ready to act)."""
    state_seq: list[int] = field(init=False)
    """Per env: the seq of the frame whose state it acts on next (the command's ``frame_seq``)."""
    unexpected: list[tuple[int, Frame]] = field(init=False)
    """Frames dropped because they came where the protocol has none (drained by the caller)."""

    def __post_init__(self) -> None:
        if self.n < 1:
            raise ValueError(f"n: at least one env, got {self.n}")
        self.orders = [InOrder() for _ in range(self.n)]
        self.queues = [deque() for _ in range(self.n)]
        self.need = [NEED_FIRST] * self.n
        self.state_seq = [-1] * self.n
        self.unexpected = []

    def is_resend(self, env: int, frame: Frame) -> bool:
        """Whether ``frame`` is the simulator publishing again the frame our last command
        answered (it did not get the command): the caller sends the command again."""
        return self.need[env] == NEED_STEP and frame.seq == self.state_seq[env]

    def push(self, env: int, frame: Frame) -> None:
        """Take a frame of env ``env`` (duplicates and out-of-order frames are sorted out)."""
        self.queues[env].extend(self.orders[env].push(frame.seq, frame))

    def next_stage(self) -> Stage | None:
        """The next stage whose frames are all here, or None (wait for more frames)."""
        if all(need == NEED_STEP for need in self.need):
            for env in range(self.n):
                self._drop_unexpected(env, first=True)
            if not all(self.queues):
                return None
            steps = [(env, self.queues[env].popleft()) for env in range(self.n)]
            for env, frame in steps:
                final = frame.terminated or frame.truncated
                self.need[env] = NEED_FIRST if final else READY
                self.state_seq[env] = frame.seq
            return Stage("learn", steps)
        for env in range(self.n):
            if self.need[env] == NEED_FIRST:
                self._drop_unexpected(env, first=False)
                if not self.queues[env]:
                    return None
        starting = [env for env in range(self.n) if self.need[env] == NEED_FIRST]
        firsts = [(env, self.queues[env].popleft()) for env in starting]
        for env, frame in firsts:
            self.state_seq[env] = frame.seq
        self.need = [NEED_STEP] * self.n
        return Stage("act", firsts)

    def _drop_unexpected(self, env: int, *, first: bool) -> None:
        """Drop queued frames of the wrong kind: first frames where a step frame is due
        (``first``), or step frames where a first frame is due."""
        queue = self.queues[env]
        while queue and queue[0].first == first:
            self.unexpected.append((env, queue.popleft()))
