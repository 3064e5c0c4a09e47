"""One valid instance of every message, and helpers to build raw payloads by hand."""

from __future__ import annotations

import json
from typing import Any

import numpy as np

from protocol.codec import MAGIC
from protocol.messages import (
    Command,
    EnvControl,
    EnvControlReply,
    EvalResult,
    Frame,
    LearnerStats,
    Message,
    PolicyAnnounce,
    PolicySnapshot,
    RunDone,
    SubtaskEvent,
)


def image(seed: int = 0) -> np.ndarray:
    return np.random.default_rng(seed).integers(0, 256, size=(5, 100, 3), dtype=np.uint8)


def frame(**changes: Any) -> Frame:
    fields: dict[str, Any] = dict(
        env="train",
        seq=7,
        step=7,
        subtask=1,
        episode=2,
        episode_step=3,
        image=image(),
        reward=0.25,
        terminated=False,
        truncated=False,
        first=False,
        subtask_end=False,
        deviation=37.5,
        pose=(0.1, -0.2, 3.0),
        progress=1.25,
        sim_time=1.4,
        applied_action=5,
    )
    if changes.get("first"):
        fields["applied_action"] = None  # a first frame follows a reset, not an action
    fields.update(changes)
    return Frame(**fields)


def samples() -> list[Message]:
    """A valid message of every type (every optional field set, nested JSON in dicts)."""
    return [
        frame(),
        frame(deviation=None, first=True, reward=0.0, episode_step=0, seq=0, step=0),
        Command.of("train", 7, 5, 3),
        SubtaskEvent(
            "train", "start", 1, "zero", 50_000, {"scene": "inverted", "k": [1, 2.5]}, 0, 3
        ),
        EnvControl("open", "eval-1", "zero", {"motor_tau": 0.1, "nested": {"a": None}}, 42),
        EnvControlReply("eval-1", False, "unknown track 'zeroo'"),
        PolicyAnnounce(4, "dqn", 50_000, 0, "subtask_end"),
        PolicySnapshot(
            4, "dqn", 50_000, 0, "subtask_end", {"arch": "cnn", "bins": 33}, bytes(range(256)) * 3
        ),
        LearnerStats(1000, 0, 12, 0.5, None, 250.0, 1000, [1.5, -3.0], {"bad_magic": 2}),
        LearnerStats(1000, -1, 12, 1.0, 0.03, 0.0, 1000, [], {}),
        EvalResult(
            2,
            4,
            {"track": "slalom", "overrides": {}},
            5000,
            2000.5,
            3,
            666.8,
            0.4001,
            [0, 10, 4000, 10, 10, 10, 960, 0, 0],
        ),
        RunDone(True, "schedule_done", "runs/x/results.json"),
    ]


def raw(header: dict[str, Any], blobs: bytes = b"", allow_nan: bool = True) -> bytes:
    """A payload with the given header dict, bypassing the encoder's checks."""
    text = json.dumps(header, allow_nan=allow_nan).encode("utf-8")
    return MAGIC + len(text).to_bytes(4, "little") + text + blobs


def raw_text(header_text: str | bytes, blobs: bytes = b"") -> bytes:
    """A payload with a literal header text (for JSON that json.dumps would never write)."""
    data = header_text.encode("utf-8") if isinstance(header_text, str) else header_text
    return MAGIC + len(data).to_bytes(4, "little") + data + blobs


def split(payload: bytes) -> tuple[dict[str, Any], bytes]:
    """Header dict and blob bytes of a payload."""
    hlen = int.from_bytes(payload[4:8], "little")
    return json.loads(payload[8 : 8 + hlen]), payload[8 + hlen :]
