"""Forged frames and an early RunDone change nothing of what the learner learns and sends."""

from __future__ import annotations

import dataclasses

from protocol.codec import decode, encode
from protocol.messages import Frame, RunDone
from services.common.ordering import digest_of
from services.learner.core import LearnerCore

from .test_act_first import Sink, assert_same, config, frame_stream, make_node

STEPS = (24, 24)


def node(total: int | None) -> tuple[LearnerCore, Sink]:
    sink = Sink()
    learner = make_node(config("qtable"), 3, total_steps=total)
    learner.emit = sink.put
    return learner, sink


def give(learner: LearnerCore, payload: bytes) -> None:
    """A frame's bytes decoded and handed over as the node does (with their digest)."""
    learner.on_frame(0, decode(payload, Frame), digest_of(payload))


def commands(sink: Sink) -> list[tuple[int, int]]:
    return [(c.frame_seq, c.action) for c in sink.sent]


def test_a_future_final_frame_and_a_changed_old_one_are_not_acted_on() -> None:
    frames = frame_stream(7, STEPS)
    clean, clean_sink = node(None)
    for f in frames:
        give(clean, encode(f))

    hostile, sink = node(None)
    victim = next(f for f in frames[20:] if not f.first and not f.terminated)
    future = dataclasses.replace(victim, terminated=True, truncated=False, reward=-1.0)
    for f in frames:
        if f.seq == 10:
            give(hostile, encode(future))  # held before: it replaced the real one
            old = frames[3]
            give(hostile, encode(dataclasses.replace(old, progress=old.progress + 1)))
        give(hostile, encode(f))
    assert commands(sink) == commands(clean_sink)
    assert_same(hostile.agent.state_dict(), clean.agent.state_dict())
    assert hostile.step == clean.step == sum(STEPS)
    assert hostile.envs[0].order.ahead == 1
    assert hostile.rejects.as_dict() == {"conflicting_duplicate": 1}


def test_run_done_is_believed_only_after_the_last_frame() -> None:
    frames: list[Frame] = frame_stream(7, STEPS)
    learner, _ = node(sum(STEPS))
    done = RunDone(ok=True, reason="complete", results_path="")
    for f in frames[:30]:
        give(learner, encode(f))
    learner.on_done(done)
    assert not learner.done and learner.rejects.as_dict() == {"premature_done": 1}
    for f in frames[30:]:
        give(learner, encode(f))
    learner.on_done(done)
    assert learner.done
