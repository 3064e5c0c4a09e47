"""``LearnerStats.detections`` and ``revisits``: optional within version 1 (an older learner's
stats decode with None), and refused when they are not increasing lists of at most 1,000 steps
(of [step, task, earlier task] triples for the returns)."""

from __future__ import annotations

from typing import Any

import pytest

from protocol.codec import RejectCounter, decode, encode, try_decode
from protocol.messages import LearnerStats
from tests.protocol.samples import raw, split


def stats(**changes: Any) -> LearnerStats:
    values: dict[str, Any] = {
        "step": 10, "subtask": 0, "episode": 1, "epsilon": 0.5, "loss": None,
        "steps_per_s": 1.0, "updates": 10, "recent_returns": [], "rejected": {},
        "detections": [3, 7],
    }  # fmt: skip
    return LearnerStats(**{**values, **changes})


def test_detections_round_trip_and_an_older_sender_decodes_as_unknown() -> None:
    assert decode(encode(stats()), LearnerStats) == stats()
    header, blobs = split(encode(stats()))
    del header["detections"]
    assert decode(raw(header, blobs), LearnerStats) == stats(detections=None)


@pytest.mark.parametrize("bad", [[3, 3], [7, 3], [-1], [1.5], "3", list(range(1001)), [True]])
def test_bad_detections_are_counted_not_fatal(bad: Any) -> None:
    header, blobs = split(encode(stats()))
    header["detections"] = bad
    counter = RejectCounter("test")
    assert try_decode(raw(header, blobs), LearnerStats, "k", counter) is None
    assert counter.as_dict() == {"bad_field:detections": 1}


def test_revisits_round_trip_and_an_older_sender_decodes_as_unknown() -> None:
    mine = stats(revisits=[[9, 2, 0], [15, 4, 1]])
    assert decode(encode(mine), LearnerStats) == mine
    header, blobs = split(encode(mine))
    del header["revisits"]
    assert decode(raw(header, blobs), LearnerStats) == stats()
    assert stats().revisits is None  # a learner that does not recognise sends none


@pytest.mark.parametrize(
    "bad",
    [[[9, 2, 2]], [[9, 2, 3]], [[9, 2]], [[15, 4, 1], [9, 2, 0]], [[-1, 2, 0]], [[9.0, 2, 0]],
     "x", [[9, 2, 0]] * 1001],
)  # fmt: skip
def test_bad_revisits_are_counted_not_fatal(bad: Any) -> None:
    header, blobs = split(encode(stats(revisits=[[9, 2, 0]])))
    header["revisits"] = bad
    counter = RejectCounter("test")
    assert try_decode(raw(header, blobs), LearnerStats, "k", counter) is None
    assert counter.as_dict() == {"bad_field:revisits": 1}
