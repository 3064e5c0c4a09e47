"""The learner builds each transition with the action the simulator applied
(``Frame.applied_action``), not the one it commanded, and counts the steps where they differ.

On the realtime clock a command that comes late leaves the previous action held; in lockstep the
two are always equal, so there the learner behaves exactly as before the field. The node is
driven without Zenoh, as in test_act_first: a scripted frame stream, the commands caught, the
applied action of each frame chosen from the command that answered the frame before it.
"""

from __future__ import annotations

import dataclasses
import json
from collections.abc import Callable

import pytest

from protocol.messages import Frame
from services.learner.agents import make_agent
from services.learner.core import LearnerCore

from .test_act_first import Sink, assert_same, config, frame_stream, give, make_node, old_order

Twist = Callable[[int, int], int | None]
"""(seq of the frame, action commanded for the frame before it) -> the frame's applied_action."""


def as_commanded(_seq: int, commanded: int) -> int | None:
    return commanded


def unknown(_seq: int, _commanded: int) -> int | None:
    return None


def every_fifth_held(seq: int, commanded: int) -> int | None:
    return (commanded + 1) % 9 if seq % 5 == 0 else commanded


def drive(node: LearnerCore, frames: list[Frame], twist: Twist) -> tuple[dict[int, int], list]:
    """Feed the frames closed loop; the commands per frame seq and the actions the agent was
    given to observe, as (frame seq, commanded, applied on the frame, observed)."""
    sink = Sink()
    commanded: dict[int, int] = {}
    observed: list[int] = []
    real_observe = node.agent.observe

    def spy(action: int, *args, **kwargs) -> None:
        observed.append(action)
        real_observe(action, *args, **kwargs)

    node.agent.observe = spy  # type: ignore[method-assign]
    log = []
    for f in frames:
        if not f.first:
            f = dataclasses.replace(f, applied_action=twist(f.seq, commanded[f.seq - 1]))
        before = len(observed)
        sent = len(sink.sent)
        give(node, f, sink)
        if len(observed) > before:
            log.append((f.seq, commanded[f.seq - 1], f.applied_action, observed[-1]))
        for cmd in sink.sent[sent:]:
            commanded[cmd.frame_seq] = cmd.action
    return commanded, log


@pytest.mark.parametrize("act_first", [False, True])
@pytest.mark.parametrize("preset", ["qtable", "dqn-er"])
def test_applied_as_commanded_changes_nothing(preset: str, act_first: bool) -> None:
    """Lockstep: the applied action is the commanded one; same actions and weights, bit for bit,
    as a stream whose frames do not say (the learner before the field)."""
    frames = frame_stream(21)
    cfg = config(preset, act_first=act_first)
    with_field, without = make_node(cfg, seed=5), make_node(cfg, seed=5)
    cmds_a, log_a = drive(with_field, frames, as_commanded)
    cmds_b, log_b = drive(without, frames, unknown)
    assert cmds_a == cmds_b and len(log_a) > 40
    assert [x[3] for x in log_a] == [x[3] for x in log_b]
    assert_same(with_field.agent.state_dict(), without.agent.state_dict())
    assert with_field.held_actions == 0 and without.held_actions == 0


@pytest.mark.parametrize("act_first", [False, True])
@pytest.mark.parametrize("preset", ["qtable", "dqn-er"])
def test_a_held_action_is_the_one_the_transition_uses_and_is_counted(
    preset: str, act_first: bool
) -> None:
    frames = frame_stream(22)
    node = make_node(config(preset, act_first=act_first), seed=6)
    _cmds, log = drive(node, frames, every_fifth_held)
    differ = [x for x in log if x[1] != x[2]]
    assert len(differ) >= 5
    for _seq, _commanded, applied, observed in log:
        assert observed == applied  # never the commanded one when they differ
    assert node.held_actions == len(differ)


def test_the_count_is_in_the_learner_stats_file(tmp_path) -> None:
    node = make_node(config("qtable"), seed=7, run_dir=tmp_path)
    _cmds, log = drive(node, frame_stream(25), every_fifth_held)
    node.close()
    stats = json.loads((tmp_path / "stats" / "learner.json").read_text())
    assert stats["held_actions"] == node.held_actions == sum(x[1] != x[2] for x in log) > 0


def test_held_transitions_train_the_agent_as_if_it_had_chosen_them() -> None:
    """The node's Q-table equals a reference agent stepped with the applied actions, and differs
    from one stepped with the commanded actions."""
    frames = frame_stream(23)
    cfg = config("qtable")
    node = make_node(cfg, seed=8)
    cmds, log = drive(node, frames, every_fifth_held)
    applied = {seq: a for seq, _c, a, _o in log}
    for use_applied, same in ((True, True), (False, False)):
        ref = make_agent(cfg, seed=8)
        chosen = old_order(ref, frames, applied if use_applied else None)
        if use_applied:
            assert chosen == cmds
        if same:
            assert_same(node.agent.state_dict(), ref.state_dict())
        else:
            with pytest.raises(AssertionError):
                assert_same(node.agent.state_dict(), ref.state_dict())


def test_the_count_survives_a_checkpoint(tmp_path) -> None:
    frames = frame_stream(24)
    cfg = config("qtable")
    node = make_node(cfg, seed=9, run_dir=tmp_path)
    drive(node, frames, every_fifth_held)
    assert node.held_actions > 0
    node.close()
    again = make_node(cfg, seed=9, run_dir=tmp_path)
    assert again.start() and again.held_actions == node.held_actions
