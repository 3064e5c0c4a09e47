"""The evaluator takes announcements only with their verified snapshot, and sub-task events
only when they fit the schedule."""

from __future__ import annotations

import dataclasses

from protocol.keys import Keys
from protocol.messages import Message, PolicyAnnounce, PolicySnapshot, SubtaskEvent
from services.evaluator.core import EvaluatorCore
from services.evaluator.settings import resolve
from tests.evaluator.fakes import LOG, FakePeers, StubSimulator, qtable_snapshot

KEYS = Keys("forged")


def ann(version: int, step: int, subtask: int, reason: str = "subtask_end") -> PolicyAnnounce:
    return PolicyAnnounce(version=version, kind="qtable", step=step, subtask=subtask,
                          reason=reason)  # type: ignore[arg-type]  # fmt: skip


def snap(a: PolicyAnnounce, **change: object) -> PolicySnapshot:
    return dataclasses.replace(qtable_snapshot(a), **change)  # type: ignore[arg-type]


def evaluator(served: dict[int, PolicySnapshot]) -> tuple[EvaluatorCore, FakePeers]:
    settings = resolve({"experiment": {"train_steps": 300, "eval_steps": 50, "seed": 1},
                        "evaluator": {"record": False}})  # fmt: skip
    peers = FakePeers(StubSimulator(), dict(served))
    emitted: list[Message] = []
    return EvaluatorCore(KEYS, settings, None, LOG, emitted.append, peers), peers


def test_forged_announcements_are_refused_and_the_real_one_is_taken() -> None:
    real = ann(1, 300, 0)
    core, peers = evaluator({1: snap(real), 5: snap(ann(5, 300, 0), reason="periodic")})
    core.on_announce(ann(0, 0, 0))  # the untrained policy as sub-task 0's
    core.on_announce(ann(9, 300, 0))  # a version the learner does not have
    core.on_announce(ann(5, 300, 0))  # one whose snapshot is another
    assert peers.fetched == [9, 5] and 1 not in core.plan.rows
    core.on_announce(real)
    core.on_announce(real)  # the learner's re-announcement: taken once
    assert peers.fetched == [9, 5, 1] and core.plan.rows[1] == 1
    assert core.snapshot_cache[1] == snap(real)
    core.on_announce(ann(2, 300, 0))  # another policy for sub-task 0
    assert core.plan.rows[1] == 1
    assert core.rejects.as_dict() == {"announce_mismatch": 2, "announce_unverified": 1,
                                      "snapshot_mismatch": 1}  # fmt: skip


def test_a_cell_waits_for_its_verified_snapshot() -> None:
    core, peers = evaluator({})
    core.on_subtask_event(SubtaskEvent(env="train", kind="start", index=0, track="straight",
                                       steps=300, overrides={}, at_step=0, count=3))  # fmt: skip
    assert core.start_next() is None  # v0 not announced yet: no job, nothing asked
    assert core.job is None and not core.plan.started
    assert peers.sim is not None and peers.sim.requests == [] and peers.fetched == []


def test_a_contradicting_subtask_event_is_refused() -> None:
    core, _ = evaluator({})
    forged = SubtaskEvent(
        env="train",
        kind="start",
        index=1,
        track="slalom",
        steps=300,
        overrides={},
        at_step=300,
        count=3,
    )
    core.on_subtask_event(forged)
    assert core.plan.settings == {} and core.schedule_count is None
    real = dataclasses.replace(forged, track="zero")
    core.on_subtask_event(real)
    assert core.plan.settings == {1: {"track": "zero", "overrides": {}}}
    assert core.rejects.as_dict() == {"schedule_mismatch": 1}


def test_a_snapshot_whose_weights_do_not_rebuild_is_refused_and_nothing_crashes() -> None:
    initial = ann(0, 0, -1, "initial")
    good = snap(initial)
    start = SubtaskEvent(env="train", kind="start", index=0, track="straight", steps=300,
                         overrides={}, at_step=0, count=3)  # fmt: skip
    forged = [
        dataclasses.replace(good, weights=good.weights[:-8]),
        dataclasses.replace(good, weights=good.weights + b"\0"),
        dataclasses.replace(good, metadata={**good.metadata, "format": 1}),
        dataclasses.replace(good, metadata={**good.metadata, "n_bins": 6}),
        dataclasses.replace(good, kind="dqn"),  # another kind than announced
    ]
    for bad in forged:
        core, _ = evaluator({0: bad})
        core.on_subtask_event(start)
        core.on_announce(initial)
        assert 0 not in core.snapshot_cache
        assert core.rejects.as_dict() == {"snapshot_mismatch": 1}
        assert core.start_next() is None and core.job is None  # waits for a real one
    core, _ = evaluator({0: good})
    core.on_subtask_event(start)
    core.on_announce(initial)
    assert core.snapshot_cache[0] == good and core.rejects.as_dict() == {}
    core.start_next()
    assert core.job is not None
