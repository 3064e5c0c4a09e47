"""The evaluator node takes announcements only with their verified snapshot, and sub-task
events only when they fit the schedule."""

from __future__ import annotations

import dataclasses
import logging

from protocol.keys import Keys
from protocol.messages import PolicyAnnounce, PolicySnapshot, SubtaskEvent
from services.evaluator.node import EvaluatorNode
from services.evaluator.settings import resolve

KEYS = Keys("forged")


def ann(version: int, step: int, subtask: int, reason: str = "subtask_end") -> PolicyAnnounce:
    return PolicyAnnounce(version=version, kind="qtable", step=step, subtask=subtask,
                          reason=reason)  # fmt: skip


def snap(a: PolicyAnnounce, **change: object) -> PolicySnapshot:
    fields = {"version": a.version, "kind": a.kind, "step": a.step, "subtask": a.subtask,
              "reason": a.reason, **change}  # fmt: skip
    return PolicySnapshot(**fields, metadata={}, weights=b"\x01")  # type: ignore[arg-type]


def evaluator(served: dict[int, PolicySnapshot]) -> tuple[EvaluatorNode, list[int]]:
    settings = resolve({"experiment": {"train_steps": 300, "eval_steps": 50, "seed": 1},
                        "evaluator": {"record": False}})  # fmt: skip
    node = EvaluatorNode(None, KEYS, settings, None, logging.getLogger("test.forged"))  # type: ignore[arg-type]
    fetched: list[int] = []

    def fetch(version: int) -> PolicySnapshot | None:
        fetched.append(version)
        return served.get(version)

    node._fetch_snapshot = fetch  # type: ignore[method-assign]
    return node, fetched


def test_forged_announcements_are_refused_and_the_real_one_is_taken() -> None:
    real = ann(1, 300, 0)
    node, fetched = evaluator({1: snap(real), 5: snap(ann(5, 300, 0), reason="periodic")})
    key = KEYS.policy_announce()
    node._on_announce(key, ann(0, 0, 0))  # the untrained policy as sub-task 0's
    node._on_announce(key, ann(9, 300, 0))  # a version the learner does not have
    node._on_announce(key, ann(5, 300, 0))  # one whose snapshot is another
    assert fetched == [9, 5] and 1 not in node.plan.rows
    node._on_announce(key, real)
    node._on_announce(key, real)  # the learner's re-announcement: taken once
    assert fetched == [9, 5, 1] and node.plan.rows[1] == 1
    assert node._snapshot(1) == snap(real)
    node._on_announce(key, ann(2, 300, 0))  # another policy for sub-task 0
    assert node.plan.rows[1] == 1
    assert node.rejects.as_dict() == {"announce_mismatch": 2, "announce_unverified": 1,
                                      "snapshot_mismatch": 1}  # fmt: skip


def test_a_cell_waits_for_its_verified_snapshot() -> None:
    node, _ = evaluator({})
    node._on_subtask_event(SubtaskEvent(env="train", kind="start", index=0, track="straight",
                                        steps=300, overrides={}, at_step=0, count=3))  # fmt: skip
    node._start_next()  # v0 not announced yet: no job, nothing asked of the simulator
    assert node.job is None and not node.plan.started


def test_a_contradicting_subtask_event_is_refused() -> None:
    node, _ = evaluator({})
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
    node._on_subtask_event(forged)
    assert node.plan.settings == {} and node.schedule_count is None
    real = dataclasses.replace(forged, track="zero")
    node._on_subtask_event(real)
    assert node.plan.settings == {1: {"track": "zero", "overrides": {}}}
    assert node.rejects.as_dict() == {"schedule_mismatch": 1}
