"""The learner acting in several training envs at once (``[experiment].train_envs`` > 1).

Zenoh I/O only; the order of learning and acting is :class:`services.learner.rounds.Rounds`.
Each round learns from every env's step frame in env order (one update per environment step),
then chooses all envs' actions in one batched forward pass and sends them, so the simulators
(spread over processes with ``sim_processes``) step in parallel while the round trip is paid
once per round instead of once per step. With ``act_first`` the round's actions are chosen and
sent first and its N updates run while the simulators step (as a single env's ``act_first``;
at an episode's or sub-task's end the round learns first). Lockstep only; no crash recovery
yet: nothing is checkpointed and a restarted learner starts again (``trackshift up`` refuses to
resume such a run). Snapshots, stats and the snapshot queryable are the single-env node's.
"""

from __future__ import annotations

from typing import Any

from protocol.actions import ACTIONS
from protocol.codec import encode, try_decode
from protocol.keys import train_env_id
from protocol.messages import Command, Frame
from protocol.session import publisher
from services.common import statefile
from services.learner.node import LearnerNode
from services.learner.rounds import Rounds
from services.policy.observation import Observation


class VectorLearnerNode(LearnerNode):
    """A learner attached to ``settings.train_envs`` training envs (see the module)."""

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        n = self.settings.train_envs
        self.env_ids = [train_env_id(i) for i in range(n)]
        self.frame_keys = [self.keys.frame(env) for env in self.env_ids]
        self.rounds = Rounds(n)
        self.cmd_pubs: list[Any] = []
        self.commands: list[bytes | None] = [None] * n
        self.actions: list[int] = [0] * n
        self.returns = [0.0] * n
        self.ends_apart = 0  # rounds in which some envs ended a sub-task and others did not
        self.unlearned = 0  # act_first: transitions observed, learned after the commands left
        if self.act_first:
            self.agent.max_pending = n

    def _frame_subscribers(self) -> list[Any]:
        subs = []
        for index, env in enumerate(self.env_ids):
            self.cmd_pubs.append(publisher(self.session, self.keys.cmd(env)))
            subs.append(
                self.session.declare_subscriber(
                    self.frame_keys[index],
                    # i=index: each callback keeps its own env
                    lambda s, i=index: self.inbox.put(("frame", (i, s.payload.to_bytes()))),
                )
            )
        return subs

    def _on_frame_message(self, payload: Any) -> None:
        index, raw = payload
        env, key = self.env_ids[index], self.frame_keys[index]
        frame = try_decode(raw, Frame, key, self.rejects)
        if frame is None:
            return
        if frame.env != env:
            self.rejects.reject(key, "env_mismatch")
            return
        command = self.commands[index]
        if self.rounds.is_resend(index, frame) and command is not None:
            self.cmd_pubs[index].put(command)  # our command was lost or late: same again
            return
        self.rounds.push(index, frame)
        while (stage := self.rounds.next_stage()) is not None:
            if stage.kind == "learn":
                self._learn_round(stage.frames)
            else:
                self._act_round(stage.frames)
                self._learn_pending()  # act first: the updates overlap the simulators' steps
        for i, _frame in self.rounds.unexpected:
            self.rejects.reject(self.frame_keys[i], "unexpected_frame")
        self.rounds.unexpected.clear()

    def _learn_round(self, frames: list[tuple[int, Frame]]) -> None:
        """Learn from every env's step frame, env by env; a sub-task's end after all of them.

        With ``act_first`` and no env at an episode's or sub-task's end, the transitions are only
        observed here and learned from (in env order) once the round's commands are sent."""
        later = self.act_first and not any(
            f.terminated or f.truncated or f.subtask_end for _, f in frames
        )
        for index, frame in frames:
            self.agent.use_env(index)
            action = self.actions[index]
            if frame.applied_action is not None:
                if frame.applied_action != action:
                    self.held_actions += 1
                action = frame.applied_action
            obs = Observation(frame.image, frame.deviation)
            self.agent.observe(action, frame.reward, obs, frame.terminated, frame.truncated)
            self.mid_step = True
            if later:
                self.unlearned += 1
            else:
                self._learn()
            self.step += 1
            self.updates += 1
            self.returns[index] += frame.reward
            self.last_seq = max(self.last_seq, frame.seq)
            if frame.terminated or frame.truncated:
                self.recent_returns.append(self.returns[index])
        ends = [frame.subtask_end for _, frame in frames]
        if any(ends):
            if not all(ends):
                self.ends_apart += 1
                ended = [i for i, e in enumerate(ends) if e]
                self.log.error("round at step %d: only envs %s ended sub-task %d", self.step,
                               ended, frames[0][1].subtask)  # fmt: skip
            self.agent.on_subtask_end(frames[0][1].subtask)
            self._snapshot("subtask_end")

    def _learn_pending(self) -> None:
        while self.unlearned:
            self.unlearned -= 1
            self._learn()

    def _act_round(self, firsts: list[tuple[int, Frame]]) -> None:
        """Reset the envs that begin an episode, then act in every env at once."""
        for index, frame in firsts:
            if frame.subtask != self.subtask:
                self.subtask = frame.subtask
                self.agent.on_subtask_start(frame.subtask)
            self.agent.use_env(index)
            self.agent.reset(Observation(frame.image, frame.deviation))
            self.returns[index] = 0.0
        actions = self.agent.act_batch(range(len(self.env_ids)))
        for index, action in enumerate(actions):
            left, right = ACTIONS[action]
            command = encode(
                Command(
                    env=self.env_ids[index],
                    frame_seq=self.rounds.state_seq[index],
                    action=action,
                    left=left,
                    right=right,
                    policy_version=max(self.version, 0),
                )
            )
            self.actions[index] = action
            self.commands[index] = command
            self.cmd_pubs[index].put(command)

    # -- no crash recovery with several envs (yet) ----------------------------------------------
    def _checkpoint(self) -> None:
        return None

    def _resume(self) -> bool:
        if self.run_dir is not None and (self.run_dir / statefile.LEARNER_FILE).exists():
            self.log.warning("train_envs > 1 does not resume: ignoring the checkpoint, "
                             "learning from scratch")  # fmt: skip
        return False

    def _request_replay(self) -> None:
        return None

    def _write_stats(self) -> None:
        self.log.info("%d envs: %d steps, %d held actions", len(self.env_ids), self.step,
                      self.held_actions)  # fmt: skip
        super()._write_stats()
