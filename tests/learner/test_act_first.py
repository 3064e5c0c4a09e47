"""``act_first``: observe -> act -> (publish) -> learn instead of observe -> learn -> act.

The agents' ``step`` is ``observe`` + ``learn``; the learner's driver (its core, fed a scripted
frame stream directly, the commands caught) keeps the paper's order exactly when
the option is off, and with it on acts on the weights from before the frame's update, repeatably,
through checkpoints and resumes.
"""

from __future__ import annotations

import copy
import logging
from pathlib import Path

import numpy as np
import pytest

from protocol.keys import Keys
from protocol.messages import Frame
from services.common import statefile
from services.common.config_file import ConfigError
from services.common.peers import NoPeers
from services.learner.agents import make_agent
from services.learner.config import LearnerConfig
from services.learner.core import LearnerCore
from services.learner.describe import describe
from services.learner.errors import DivergenceError
from services.learner.presets import get_preset
from services.learner.settings import LearnerSettings
from services.policy.observation import Observation
from tests.streams import frame_stream

from .helpers import Sink, random_obs

SMALL = {
    "qtable": {},
    "qtable-speedy": {},
    "dqn-er": {"buffer_size": 64, "batch_size": 4, "target_update_period": 10},
    "dqn-nsr": {"buffer_size": 16, "target_update_period": 10},
    "dqn-agem": {"buffer_size": 16, "memory_batch_size": 4, "target_update_period": 10},
}


def config(preset: str, **changes) -> LearnerConfig:
    return get_preset(preset, {**SMALL[preset], **changes})


# -- a scripted training stream and the learner's core ------------------------------------
def final(f: Frame) -> bool:
    return f.terminated or f.truncated


def make_node(
    cfg: LearnerConfig, seed: int, run_dir: Path | None = None, every: int = 10**9, **settings
) -> LearnerCore:
    """The learner's core on its own (``settings``: more LearnerSettings fields)."""
    return LearnerCore(
        Keys("act-first"), LearnerSettings("test", cfg, seed, **settings), run_dir,
        logging.getLogger("test.act_first"), Sink().put, NoPeers(), checkpoint_every=every,
    )  # fmt: skip


def give(core: LearnerCore, frame: Frame, sink: Sink, index: int = 0) -> None:
    """One frame to the core, its commands into ``sink``."""
    core.emit = sink.put
    core.on_frame(index, frame)


def prev_action(core: LearnerCore, index: int = 0) -> int | None:
    """The action last commanded in env ``index``, None after a final frame."""
    command = core.envs[index].command
    return None if command is None else command.action


def feed(node: LearnerCore, frames: list[Frame]) -> dict[int, int]:
    """The frames through the core in order; the action sent for each seq."""
    sink = Sink()
    for f in frames:
        give(node, f, sink)
    return {c.frame_seq: c.action for c in sink.sent}


def old_order(agent, frames: list[Frame], taken: dict[int, int] | None = None) -> dict[int, int]:
    """The learner node's frame handling before act_first (``step`` then ``act``).

    :param taken: frame seq -> the action to learn from for that frame's transition (default:
        the agent's own previous action).
    """
    prev, subtask, actions = None, -1, {}
    for f in frames:
        if f.subtask != subtask:
            subtask = f.subtask
            agent.on_subtask_start(f.subtask)
        obs = Observation(f.image, f.deviation)
        if f.first or prev is None:
            agent.reset(obs)
        else:
            a = prev if taken is None else taken[f.seq]
            agent.step(a, f.reward, obs, f.terminated, f.truncated)
        if f.subtask_end:
            agent.on_subtask_end(f.subtask)
        if f.terminated or f.truncated:
            prev = None
            continue
        prev = agent.act()
        actions[f.seq] = prev
    return actions


def assert_same(a, b, where: str = "state") -> None:
    """Two agents' state dicts (or pieces of them) equal bit for bit."""
    if isinstance(a, dict):
        assert isinstance(b, dict) and set(a) == set(b), where
        for k in a:
            assert_same(a[k], b[k], f"{where}.{k}")
    elif isinstance(a, list | tuple):
        assert isinstance(b, list | tuple) and len(a) == len(b), where
        for i, (x, y) in enumerate(zip(a, b, strict=True)):
            assert_same(x, y, f"{where}[{i}]")
    elif isinstance(a, np.ndarray) or isinstance(b, np.ndarray):
        assert np.array_equal(np.asarray(a), np.asarray(b)), where
    else:
        assert a == b, where


# -- the agents: step = observe + learn --------------------------------------------------------
@pytest.mark.parametrize("preset", list(SMALL))
def test_step_is_observe_then_learn(preset):
    a, b = make_agent(config(preset), seed=3), make_agent(config(preset), seed=3)
    rng = np.random.default_rng(0)
    first = random_obs(rng)
    for agent in (a, b):
        agent.on_subtask_start(0)
        agent.reset(first)
    for i in range(40):
        obs, r, term = random_obs(rng), float(rng.uniform(-1, 0.5)), i % 13 == 12
        x, y = a.act(), b.act()
        assert x == y
        ma = a.step(x, r, obs, term, False)
        b.observe(y, r, obs, term, False)
        assert b.learn() == ma
        if term:
            a.reset(first)
            b.reset(first)
    assert_same(a.state_dict(), b.state_dict())


@pytest.mark.parametrize("preset", ["qtable", "dqn-er"])
def test_observe_and_learn_must_alternate(preset):
    agent = make_agent(config(preset), seed=0)
    rng = np.random.default_rng(1)
    agent.reset(random_obs(rng))
    with pytest.raises(RuntimeError, match="learn"):
        agent.learn()
    agent.observe(agent.act(), 0.1, random_obs(rng), False, False)
    with pytest.raises(RuntimeError, match="not learned"):
        agent.observe(0, 0.1, random_obs(rng), False, False)
    with pytest.raises(RuntimeError, match="state_dict"):
        agent.state_dict()  # a checkpoint never holds a half-done step
    agent.learn()
    agent.state_dict()


# -- the core: the default order is today's, act_first acts before the update ------------------
@pytest.mark.parametrize("preset", ["qtable", "qtable-speedy", "dqn-er", "dqn-nsr"])
def test_default_order_gives_exactly_the_old_actions_and_weights(preset):
    frames = frame_stream(5)
    cfg = config(preset)
    node = make_node(cfg, seed=11)
    ref = make_agent(cfg, seed=11)
    assert feed(node, frames) == old_order(ref, frames)
    assert_same(node.agent.state_dict(), ref.state_dict())


@pytest.mark.parametrize("preset", ["qtable", "dqn-er", "dqn-agem"])
def test_act_first_acts_on_the_weights_from_before_the_frames_update(preset):
    frames = frame_stream(6)
    node = make_node(config(preset, act_first=True), seed=12)
    sink = Sink()
    stale_acts = 0
    for f in frames:
        prev, subtask = prev_action(node), node.subtask
        learns = prev is not None and not f.first
        before = copy.deepcopy(node.agent)  # the agent as the frame finds it
        give(node, f, sink)
        if f.terminated or f.truncated:
            continue
        cmd = sink.sent[-1]
        assert cmd.frame_seq == f.seq
        # The command is what the copy chooses after observing the frame, without learning ...
        if f.subtask != subtask:
            before.on_subtask_start(f.subtask)
        obs = Observation(f.image, f.deviation)
        if learns:
            before.observe(prev, f.reward, obs, f.terminated, f.truncated)
        else:
            before.reset(obs)
        assert cmd.action == before.act()
        if learns:
            # ... and the node learned from the transition after choosing, as the copy does now.
            before.learn()
            assert_same(node.agent.state_dict(), before.state_dict())
            stale_acts += 1
    assert stale_acts > 30


def test_act_first_changes_what_is_learned():
    frames = frame_stream(7)
    plain = feed(make_node(config("dqn-er"), seed=3), frames)
    first = feed(make_node(config("dqn-er", act_first=True), seed=3), frames)
    assert plain.keys() == first.keys()
    assert plain != first  # another order of the generator's draws and of the updates


@pytest.mark.parametrize("preset", ["qtable", "dqn-er"])
def test_a_seeded_act_first_run_repeats_bit_for_bit(preset):
    frames = frame_stream(8)
    cfg = config(preset, act_first=True)
    a, b = make_node(cfg, seed=4), make_node(cfg, seed=4)
    assert feed(a, frames) == feed(b, frames)
    assert_same(a.agent.state_dict(), b.agent.state_dict())
    assert (a.step, a.last_loss, list(a.recent_returns)) == (
        b.step,
        b.last_loss,
        list(b.recent_returns),
    )


@pytest.mark.parametrize("act_first", [False, True])
@pytest.mark.parametrize("preset", ["qtable", "dqn-er", "dqn-agem"])
def test_a_resumed_run_continues_as_the_uninterrupted_one(tmp_path, preset, act_first):
    """The node-level mirror of tests/integration/test_recovery.py: the learner dies between two
    checkpoints, a new one resumes from the last and answers every later frame as the
    uninterrupted learner did."""
    frames = frame_stream(9, (30, 30))
    cfg = config(preset, act_first=act_first)
    clean = make_node(cfg, seed=5)
    expected = feed(clean, frames)
    crashed = make_node(cfg, seed=5, run_dir=tmp_path, every=7)
    assert feed(crashed, frames[:45]) == {s: a for s, a in expected.items() if s < 45}
    resumed = make_node(cfg, seed=99, run_dir=tmp_path, every=7)
    assert resumed.start()
    assert 0 < resumed.last_seq < 44 and resumed.step % 7 == 0  # a checkpoint, not the crash
    start = resumed.last_seq + 1
    assert feed(resumed, frames[start:]) == {s: a for s, a in expected.items() if s >= start}
    assert_same(resumed.agent.state_dict(), clean.agent.state_dict())
    assert resumed.step == clean.step and resumed.last_loss == clean.last_loss


def test_divergence_with_act_first_keeps_the_last_good_checkpoint(tmp_path, monkeypatch):
    frames = frame_stream(10)
    node = make_node(config("dqn-er", act_first=True), seed=6, run_dir=tmp_path, every=5)
    feed(node, frames[:12])
    i = 12  # the next frame the node learns from and answers
    while (
        prev_action(node) is None or frames[i].first or frames[i].terminated or frames[i].truncated
    ):
        give(node, frames[i], Sink())
        i += 1
    path = tmp_path / statefile.LEARNER_FILE
    good = path.read_bytes()
    learn = node.agent.learn

    def diverge():
        learn()
        raise DivergenceError("loss is nan")

    monkeypatch.setattr(node.agent, "learn", diverge)
    sink = Sink()
    node.step = 4  # this frame's step is a checkpoint step: a diverged one must not be written
    with pytest.raises(DivergenceError):
        give(node, frames[i], sink)
    assert sink.sent[-1].frame_seq == frames[i].seq  # acted, then diverged
    assert node.mid_step  # so close() writes no final checkpoint either
    assert path.read_bytes() == good
    node.close()  # the end of the run, as the node and the in-process runner end it
    assert path.read_bytes() == good
    assert statefile.load(path, "learner")["driver"]["step"] % 5 == 0


# -- the config field ----------------------------------------------------------------------------
def test_act_first_config_field():
    assert LearnerConfig().act_first is False
    assert get_preset("dqn-er").act_first is False
    assert LearnerConfig.from_mapping({"act_first": True}).act_first is True
    for bad in (1, 0, "true", None):
        with pytest.raises(ConfigError) as err:
            LearnerConfig.from_mapping({"act_first": bad})
        assert err.value.field == "act_first"
    with pytest.raises(ConfigError) as err:
        LearnerConfig(act_first=1).validate()  # type: ignore[arg-type]
    assert err.value.field == "act_first"
    assert "act_first" in describe(get_preset("dqn-er", {"act_first": True}))


OLDER_BUILD = r"\(written by an older build, before the field existed\); rerun with --fresh"


@pytest.mark.parametrize("preset", ["qtable", "dqn-er"])
def test_checkpoints_without_the_field_and_other_orders_are_refused(preset):
    a = make_agent(config(preset), seed=1)
    rng = np.random.default_rng(2)
    a.reset(random_obs(rng))
    a.step(a.act(), 0.1, random_obs(rng), False, False)
    make_agent(config(preset), seed=2).load_state_dict(a.state_dict())  # this build's: resumes
    old = a.state_dict()
    old["config"] = {k: v for k, v in old["config"].items() if k != "act_first"}
    with pytest.raises(ValueError, match=f"config: checkpoint has no act_first {OLDER_BUILD}"):
        make_agent(config(preset), seed=2).load_state_dict(old)
    with pytest.raises(ValueError, match="other values for act_first"):
        make_agent(config(preset, act_first=True), seed=2).load_state_dict(a.state_dict())


def test_agem_checkpoints_without_reference_period_or_with_unknown_fields_are_refused():
    a = make_agent(config("dqn-agem"), seed=1)
    rng = np.random.default_rng(2)
    a.on_subtask_start(0)
    a.reset(random_obs(rng))
    a.step(a.act(), 0.1, random_obs(rng), False, False)
    old = a.state_dict()
    old["config"] = {k: v for k, v in old["config"].items() if k != "reference_period"}
    with pytest.raises(ValueError, match=f"checkpoint has no reference_period {OLDER_BUILD}"):
        make_agent(config("dqn-agem"), seed=2).load_state_dict(old)
    other = a.state_dict()
    other["config"]["retired_field"] = 1
    with pytest.raises(ValueError, match=r"does not know, retired_field \(written by another"):
        make_agent(config("dqn-agem"), seed=2).load_state_dict(other)
    with pytest.raises(ValueError, match="other values for reference_period"):
        make_agent(config("dqn-agem", reference_period=3), seed=2).load_state_dict(a.state_dict())
    # another method's checkpoint lacks A-GEM's settings: the method is what is named
    with pytest.raises(ValueError, match=r"other values for .*\bmethod\b"):
        make_agent(config("dqn-agem"), seed=2).load_state_dict(
            make_agent(config("dqn-er"), seed=1).state_dict()
        )


def test_a_learner_checkpoint_from_an_older_build_is_refused_naming_the_field(tmp_path):
    frames = frame_stream(11)
    node = make_node(config("qtable"), seed=5, run_dir=tmp_path, every=7)
    feed(node, frames[:20])
    path = tmp_path / statefile.LEARNER_FILE
    state = statefile.load(path, "learner")
    del state["agent"]["config"]["act_first"]
    statefile.save(path, "learner", state)
    with pytest.raises(statefile.StateFileError) as err:
        make_node(config("qtable"), seed=5, run_dir=tmp_path, every=7).start()
    message = str(err.value)
    assert message.startswith("checkpoints/learner.safetensors: does not match this learner")
    assert "checkpoint has no act_first (written by an older build" in message
