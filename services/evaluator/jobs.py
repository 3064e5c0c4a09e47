"""One evaluation: a frozen policy driven with epsilon = 0 on an env of the evaluator's own.

Pure logic: the node hands it decoded frames of its env and publishes the commands it returns.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Protocol

from protocol.messages import Frame
from services.evaluator.metrics import ActionCounts, EpisodeTracker, PhaseStats


class FrozenPolicy(Protocol):
    """What an evaluation needs of a policy (``services.policy.greedy.GreedyPolicy``)."""

    def reset(self, obs: Any) -> None: ...

    def act(self, obs: Any) -> int: ...


ObservationFactory = Any  # callable (image, deviation) -> observation; the policy module's


@dataclass
class EvalJob:
    """Run ``policy`` for ``steps`` actions on env ``env`` and sum what the frames report.

    :param name: a label (``subtask0/straight``) for logs and recordings.
    :param subtask: the sub-task whose end froze the policy.
    :param version: the policy version evaluated.
    :param setting: ``{"track": ..., "overrides": {...}}`` the env is opened on.
    :param steps: evaluation steps (actions).
    :param env: the env id the simulator serves it on.
    """

    name: str
    subtask: int
    version: int
    setting: dict[str, Any]
    steps: int
    env: str
    policy: FrozenPolicy | None = None
    make_obs: ObservationFactory = None
    stats: PhaseStats = field(default_factory=PhaseStats)
    actions: ActionCounts = field(default_factory=ActionCounts)
    episodes: EpisodeTracker = field(default_factory=EpisodeTracker)
    deviation_trace: list[float | None] = field(default_factory=list)
    action_trace: list[int] = field(default_factory=list)
    trace_limit: int = 1000
    last_seq: int = -1
    ahead: int = 0
    """Frames dropped because their seq was past the next one (an env's frames come in order
    from 0, and an evaluation env is never replayed: such a frame is forged)."""
    last_action: int | None = None
    done: bool = False

    def on_frame(self, frame: Frame) -> int | None:
        """Account for a frame; the action to send, or None (final frame, stale, or done).

        A re-sent frame (same ``seq``) is answered with the same action and counted once.
        """
        if self.done or self.policy is None or frame.seq < self.last_seq:
            return None
        if frame.seq == self.last_seq:
            # The simulator re-sent the frame: our command was lost; send the same one again.
            return self.last_action
        if frame.seq > self.last_seq + 1:
            self.ahead += 1
            return None
        self.last_seq = frame.seq
        self.last_action = None
        self.stats.add(frame)
        self.episodes.add(frame)
        if len(self.deviation_trace) < self.trace_limit:
            self.deviation_trace.append(frame.deviation)
        if self.stats.steps >= self.steps:
            self.done = True
            return None
        if frame.terminated or frame.truncated:
            return None
        obs = self.make_obs(frame.image, frame.deviation)
        if frame.first:
            self.policy.reset(obs)
        action = int(self.policy.act(obs))
        self.actions.add(action)
        if len(self.action_trace) < self.trace_limit:
            self.action_trace.append(action)
        self.last_action = action
        return action
