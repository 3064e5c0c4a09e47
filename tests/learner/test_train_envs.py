"""A learner acting in several training envs at once: the rounds, batched acting, the driver.

The learner's core is driven by scripted simulators (open-loop frame streams, one per
env) that answer each command with the env's next frames; deliveries are interleaved at random,
so the tests check that what is learned and sent does not depend on arrival order.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from protocol.keys import train_env_id
from protocol.messages import Command, Frame
from services.common.config_file import ConfigError
from services.learner.agents import make_agent
from services.learner.core import LearnerCore
from services.learner.settings import resolve

from .helpers import random_obs
from .test_act_first import Sink, assert_same, config, final, frame_stream, make_node


def env_stream(env: int, seed: int, subtask_steps: tuple[int, ...] = (16, 16)) -> list[Frame]:
    """Env ``env``'s frames (its own id and content)."""
    return [
        dataclasses.replace(f, env=train_env_id(env))
        for f in frame_stream(seed + 101 * env, subtask_steps)
    ]


def answers(stream: list[Frame], seq: int) -> list[Frame]:
    """The frames a simulator publishes after stepping the frame ``seq``: the step frame, and
    the next episode's (or sub-task's) first frame after a final one."""
    i = next(k for k, f in enumerate(stream) if f.seq == seq) + 1
    out = [stream[i]] if i < len(stream) else []
    if out and final(out[0]) and i + 1 < len(stream) and stream[i + 1].first:
        out.append(stream[i + 1])
    return out


class FakeSims:
    """Scripted lockstep simulators of ``n`` envs around a learner core."""

    def __init__(self, node: LearnerCore, streams: list[list[Frame]], order_seed: int):
        self.node, self.streams = node, streams
        self.rng = np.random.default_rng(order_seed)
        self.sinks = [Sink() for _ in streams]
        ids = [train_env_id(i) for i in range(len(streams))]
        node.emit = lambda msg: (
            self.sinks[ids.index(msg.env)].put(msg) if isinstance(msg, Command) else None
        )
        self.read = [0] * len(streams)
        self.answered: list[set[int]] = [set() for _ in streams]
        self.inflight: list[tuple[int, Frame]] = [(i, s[0]) for i, s in enumerate(streams)]
        self.commands: list[list[Command]] = [[] for _ in streams]

    def run(self, resend_every: int = 0) -> None:
        delivered = 0
        while self.inflight:
            # Envs in any order, each env's frames in order: one publisher each delivers so.
            env = self.inflight[int(self.rng.integers(len(self.inflight)))][0]
            first = next(j for j, (e, _) in enumerate(self.inflight) if e == env)
            env, frame = self.inflight.pop(first)
            self.node.on_frame(env, frame)
            delivered += 1
            if resend_every and delivered % resend_every == 0:
                # the simulator publishes its pending frame again (as after resend_after)
                self.node.on_frame(env, frame)
            for i, sink in enumerate(self.sinks):
                for cmd in sink.sent[self.read[i] :]:
                    self.commands[i].append(cmd)
                    if cmd.frame_seq in self.answered[i]:
                        continue  # a repeated command: the simulator drops it as stale
                    self.answered[i].add(cmd.frame_seq)
                    for f in answers(self.streams[i], cmd.frame_seq):
                        self.inflight.append((i, f))
                self.read[i] = len(sink.sent)


def vector_node(preset: str, n: int, seed: int = 5, **changes) -> LearnerCore:
    return make_node(config(preset, **changes), seed, train_envs=n)


def run_envs(preset: str, n: int, order_seed: int, resend_every: int = 0, **changes):
    node = vector_node(preset, n, **changes)
    sims = FakeSims(node, [env_stream(i, seed=9) for i in range(n)], order_seed)
    sims.run(resend_every)
    return node, sims


# -- the rounds ----------------------------------------------------------------------------------
def round_core(n: int) -> tuple[LearnerCore, Sink]:
    sink = Sink()
    core = vector_node("qtable", n)
    core.emit = sink.put
    return core, sink


def test_rounds_learn_only_when_every_env_answered_and_act_only_when_every_env_has_a_state():
    a, b = env_stream(0, 1), env_stream(1, 1)
    core, sink = round_core(2)
    core.on_frame(0, a[0])
    assert sink.sent == []  # env 1's first frame is missing
    core.on_frame(1, b[0])
    assert [(c.env, c.frame_seq) for c in sink.sent] == [("train", 0), ("train-1", 0)]
    core.on_frame(1, b[1])
    assert core.step == 0 and len(sink.sent) == 2  # wait for both step frames
    core.on_frame(0, a[1])
    assert core.step == 2
    assert [(c.env, c.frame_seq) for c in sink.sent[2:]] == [("train", 1), ("train-1", 1)]


def test_after_a_final_step_frame_the_round_waits_for_that_envs_first_frame():
    a = env_stream(0, 2)
    k = next(j for j, f in enumerate(a) if j > 0 and final(f) and not f.subtask_end)
    # env 1 goes on where env 0's episode ends
    b = [dataclasses.replace(f, env="train-1", terminated=False, truncated=False, first=j == 0,
                             subtask_end=False) for j, f in enumerate(a[: k + 1])]  # fmt: skip
    core, sink = round_core(2)
    for j in range(k):
        core.on_frame(0, a[j])
        core.on_frame(1, b[j])
    sent = len(sink.sent)
    core.on_frame(0, a[k])
    core.on_frame(1, b[k])
    assert core.step == 2 * k and len(sink.sent) == sent  # learned; env 0 has no state yet
    core.on_frame(0, a[k + 1])
    assert [(c.env, c.frame_seq) for c in sink.sent[sent:]] == [
        ("train", a[k + 1].seq),
        ("train-1", b[k].seq),
    ]


def test_frames_where_the_protocol_has_none_are_dropped_and_reported():
    a = env_stream(0, 3)
    core, sink = round_core(1)
    core.on_frame(0, dataclasses.replace(a[1], seq=0))  # a step frame where a first frame is due
    assert sink.sent == [] and core.rejects.as_dict() == {"unexpected_frame": 1}


def test_a_resent_frame_is_answered_again_and_a_later_one_is_not_resent():
    a = env_stream(0, 4)
    core, sink = round_core(1)
    core.on_frame(0, a[0])
    core.on_frame(0, a[0])  # the simulator published it again: our command was lost
    assert [c.frame_seq for c in sink.sent] == [0, 0]
    core.on_frame(0, a[1])
    core.on_frame(0, a[0])  # an old frame once its step is answered: nothing
    assert [c.frame_seq for c in sink.sent] == [0, 0, 1]


def test_the_driver_needs_an_env():
    with pytest.raises(ValueError, match="at least one"):
        vector_node("qtable", 0)


# -- the agents ---------------------------------------------------------------------------------
@pytest.mark.parametrize("preset", ["qtable", "dqn-er"])
def test_act_batch_of_one_env_is_act(preset):
    a, b = make_agent(config(preset), seed=3), make_agent(config(preset), seed=3)
    rng = np.random.default_rng(0)
    obs = random_obs(rng)
    a.reset(obs)
    b.reset(obs)
    for _ in range(40):
        (batched,) = a.act_batch([0])
        assert batched == b.act()
        obs = random_obs(rng)
        a.use_env(0)
        a.step(batched, 0.1, obs, False, False)
        b.step(batched, 0.1, obs, False, False)


@pytest.mark.parametrize("preset", ["qtable", "dqn-er"])
def test_each_env_keeps_its_own_state(preset):
    """Acting in env 1 between env 0's steps changes nothing of env 0's greedy choice."""
    solo, multi = make_agent(config(preset), seed=4), make_agent(config(preset), seed=4)
    rng = np.random.default_rng(1)
    first, other = random_obs(rng, 10.0), random_obs(rng, 90.0)
    solo.reset(first)
    multi.use_env(0)
    multi.reset(first)
    multi.use_env(1)
    multi.reset(other)
    multi.use_env(0)
    assert_same(solo.state_dict(), multi.state_dict())


# -- the driver ------------------------------------------------------------------------------------
@pytest.mark.parametrize(
    ("preset", "act_first"),
    [("qtable", False), ("dqn-er", False), ("dqn-agem", False), ("dqn-er", True),
     ("dqn-nsr", True)],
)  # fmt: skip
def test_what_is_learned_and_sent_does_not_depend_on_arrival_order(preset, act_first):
    node_a, sims_a = run_envs(preset, 3, order_seed=1, act_first=act_first)
    node_b, sims_b = run_envs(preset, 3, order_seed=2, act_first=act_first)
    sent_a = [[(c.frame_seq, c.action) for c in cmds] for cmds in sims_a.commands]
    sent_b = [[(c.frame_seq, c.action) for c in cmds] for cmds in sims_b.commands]
    assert sent_a == sent_b
    assert_same(node_a.agent.state_dict(), node_b.agent.state_dict())
    # one update per environment step, over all envs; a snapshot at each sub-task's end
    steps = sum(1 for i in range(3) for f in env_stream(i, 9) if not f.first)
    assert node_a.step == steps
    assert node_a.agent.updates == steps * node_a.settings.config.repeat_update
    assert node_a.version == 1  # v0 and v1 at the two ends (run() would add the initial one)
    assert not node_a.rejects.as_dict() and node_a.ends_apart == 0


def test_every_env_is_acted_in_on_its_own_frames():
    _node, sims = run_envs("dqn-er", 2, order_seed=3)
    for i, cmds in enumerate(sims.commands):
        wanted = [f.seq for f in env_stream(i, 9) if not final(f)]
        assert [c.frame_seq for c in cmds] == wanted
        assert {c.env for c in cmds} == {train_env_id(i)}


def test_a_resent_frame_gets_the_same_command_again():
    _, plain = run_envs("dqn-er", 2, order_seed=4)
    node, resent = run_envs("dqn-er", 2, order_seed=4, resend_every=5)
    repeats = sum(len(c) for c in resent.commands) - sum(len(c) for c in plain.commands)
    assert repeats > 0
    # the same commands, some sent twice in a row
    for a, b in zip(plain.commands, resent.commands, strict=True):
        dedup = [c for k, c in enumerate(b) if k == 0 or c != b[k - 1]]
        assert dedup == a
    assert not node.rejects.as_dict()


@pytest.mark.parametrize("preset", ["dqn-er", "dqn-nsr"])
def test_act_first_acts_before_the_rounds_updates_and_still_learns_every_step(preset):
    plain, sims_plain = run_envs(preset, 2, order_seed=6)
    first, sims_first = run_envs(preset, 2, order_seed=6, act_first=True)
    assert first.step == plain.step and first.unlearned == 0
    assert first.agent.updates == plain.agent.updates == plain.step * 3 ** (preset == "dqn-nsr")
    assert first.agent._pending == type(first.agent._pending)()  # nothing left unlearned
    # acting on the weights from before the round's updates changes what is done
    sent = [[c.action for c in cmds] for cmds in sims_plain.commands]
    assert sent != [[c.action for c in cmds] for cmds in sims_first.commands]


def test_an_agent_holds_one_observed_transition_unless_told_more():
    agent = make_agent(config("dqn-er"), seed=1)
    rng = np.random.default_rng(2)
    agent.reset(random_obs(rng))
    agent.observe(1, 0.1, random_obs(rng), False, False)
    with pytest.raises(RuntimeError, match="not learned from"):
        agent.observe(1, 0.1, random_obs(rng), False, False)
    agent.max_pending = 2
    agent.observe(2, 0.2, random_obs(rng), False, False)
    agent.learn()
    agent.learn()
    with pytest.raises(RuntimeError, match="no observed transition"):
        agent.learn()


def test_a_frame_of_another_env_on_an_envs_key_is_rejected():
    node = vector_node("qtable", 2)
    node.on_frame(1, env_stream(0, 1)[0])
    assert node.rejects.as_dict() == {"env_mismatch": 1}


# -- the settings ---------------------------------------------------------------------------------
def test_train_envs_in_the_learner_settings():
    doc = {"experiment": {"preset": "dqn-er", "train_envs": 4}}
    assert resolve(doc).train_envs == 4
    assert resolve({"experiment": {"preset": "dqn-er"}}).train_envs == 1
    both = resolve({"experiment": {"preset": "dqn-er", "train_envs": 2},
                    "learner": {"act_first": True}})  # fmt: skip
    assert both.train_envs == 2 and both.config.act_first
    for bad in (0, "4", 2.0, True, 65):
        with pytest.raises(ConfigError, match=r"\[experiment\]\.train_envs"):
            resolve({"experiment": {"preset": "dqn-er", "train_envs": bad}})
    with pytest.raises(ConfigError, match="lockstep"):
        resolve({"experiment": {"preset": "dqn-er", "train_envs": 2, "realtime": True}})
