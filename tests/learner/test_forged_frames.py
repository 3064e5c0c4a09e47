"""Forged frames and an early RunDone change nothing of what the learner learns and sends."""

from __future__ import annotations

import dataclasses
import logging

from protocol.codec import decode, encode
from protocol.keys import Keys
from protocol.messages import Command, Frame, RunDone
from services.learner.node import LearnerNode
from services.learner.settings import LearnerSettings

from .test_act_first import Sink, assert_same, config, frame_stream

STEPS = (24, 24)


def node(total: int | None) -> tuple[LearnerNode, Sink]:
    learner = LearnerNode(
        None, Keys("forged"), LearnerSettings("test", config("qtable"), 3, total_steps=total),
        None, logging.getLogger("test.forged"),
    )  # type: ignore[arg-type]  # fmt: skip
    learner.announce_pub = Sink()
    learner.cmd_pub = sink = Sink()
    asked: list[int] = []
    learner._request_replay = lambda: asked.append(learner.order.next_seq)  # type: ignore[method-assign]
    return learner, sink


def commands(sink: Sink) -> list[tuple[int, int]]:
    return [(c.frame_seq, c.action) for c in (decode(p, Command) for p in sink.sent)]


def test_a_future_final_frame_and_a_changed_old_one_are_not_acted_on() -> None:
    frames = frame_stream(7, STEPS)
    clean, clean_sink = node(None)
    for f in frames:
        clean._on_frame_message(encode(f))

    hostile, sink = node(None)
    victim = next(f for f in frames[20:] if not f.first and not f.terminated)
    future = dataclasses.replace(victim, terminated=True, truncated=False, reward=-1.0)
    for f in frames:
        if f.seq == 10:
            hostile._on_frame_message(encode(future))  # held before: it replaced the real one
            old = frames[3]
            hostile._on_frame_message(encode(dataclasses.replace(old, progress=old.progress + 1)))
        hostile._on_frame_message(encode(f))
    assert commands(sink) == commands(clean_sink)
    assert_same(hostile.agent.state_dict(), clean.agent.state_dict())
    assert hostile.step == clean.step == sum(STEPS)
    assert hostile.order.ahead == 1
    assert hostile.rejects.as_dict() == {"conflicting_duplicate": 1}


def test_run_done_is_believed_only_after_the_last_frame() -> None:
    frames: list[Frame] = frame_stream(7, STEPS)
    learner, _ = node(sum(STEPS))
    done = encode(RunDone(ok=True, reason="complete", results_path=""))
    for f in frames[:30]:
        learner._on_frame_message(encode(f))
    learner._on_done(done)
    assert not learner.done and learner.rejects.as_dict() == {"premature_done": 1}
    for f in frames[30:]:
        learner._on_frame_message(encode(f))
    learner._on_done(done)
    assert learner.done
