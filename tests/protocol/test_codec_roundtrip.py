"""Every message survives encode -> decode unchanged; the layout is as documented."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest

from protocol.codec import MAGIC, decode, decode_any, encode
from protocol.errors import ProtocolError
from protocol.messages import (
    MESSAGE_TYPES,
    Command,
    Frame,
    LearnerStats,
    Message,
    PolicySnapshot,
)
from tests.protocol.samples import frame, image, raw, samples, split


@pytest.mark.parametrize("msg", samples(), ids=lambda m: type(m).__name__)
def test_round_trip(msg: Message) -> None:
    payload = encode(msg)
    assert payload[:4] == MAGIC
    back = decode(payload, type(msg))
    assert type(back) is type(msg)
    assert back == msg
    assert decode_any(payload) == msg
    assert encode(back) == payload  # deterministic, canonical
    assert len(payload) <= type(msg).MAX_BYTES
    hlen = int.from_bytes(payload[4:8], "little")
    assert (8 + hlen) % 8 == 0  # blobs start aligned


def test_every_type_has_a_sample_and_constants() -> None:
    assert {type(m) for m in samples()} == set(MESSAGE_TYPES)
    schemas = [t.SCHEMA for t in MESSAGE_TYPES]
    assert len(set(schemas)) == len(schemas)
    for t in MESSAGE_TYPES:
        assert t.SCHEMA.startswith("trackshift.")
        assert t.VERSION >= 1


def test_frame_layout_and_image() -> None:
    f = frame()
    payload = encode(f)
    header, blobs = split(payload)
    assert header["schema"] == "trackshift.frame" and header["v"] == 1
    assert header["blobs"] == [
        {"name": "image", "dtype": "uint8", "shape": [5, 100, 3], "offset": 0, "nbytes": 1500}
    ]
    assert blobs == f.image.tobytes()
    assert 1500 < len(payload) < 2048  # ~1.5 KB a frame
    back = decode(payload, Frame)
    np.testing.assert_array_equal(back.image, image())
    assert not back.image.flags.writeable
    assert back.pose == (0.1, -0.2, 3.0) and isinstance(back.pose, tuple)


def test_frame_equality_sees_the_image() -> None:
    other = image(1)
    assert frame() != frame(image=other)
    assert frame() != frame(seq=8)


def test_constructed_frame_owns_a_read_only_image() -> None:
    img = image()
    f = frame(image=img)
    img[0, 0, 0] ^= 0xFF
    assert f.image[0, 0, 0] != img[0, 0, 0]
    assert not f.image.flags.writeable
    with pytest.raises(dataclasses.FrozenInstanceError):
        f.seq = 3  # type: ignore[misc]


def test_decode_from_bytearray_and_memoryview() -> None:
    payload = encode(frame())
    assert decode(bytearray(payload), Frame) == frame()
    assert decode(memoryview(payload), Frame) == frame()
    buf = bytearray(payload)
    f = decode(buf, Frame)
    buf[-1] ^= 0xFF  # the message must not alias a mutable buffer
    assert f == frame()


def test_ints_accepted_for_floats() -> None:
    header, blobs = split(encode(frame()))
    header.update(reward=0, progress=2, sim_time=1, pose=[0, 1, 2], deviation=50)
    f = decode(raw(header, blobs), Frame)
    assert type(f.reward) is float and f.reward == 0.0
    assert f.pose == (0.0, 1.0, 2.0) and all(type(x) is float for x in f.pose)
    assert type(f.deviation) is float


def test_unknown_fields_and_blobs_are_ignored() -> None:
    header, blobs = split(encode(frame()))
    header["future_field"] = {"anything": [1, 2]}
    header["blobs"].append(
        {"name": "depth", "dtype": "float32", "shape": [2], "offset": 1500, "nbytes": 8}
    )
    assert decode(raw(header, blobs + b"\x00" * 8), Frame) == frame()


def test_large_snapshot_round_trip() -> None:
    weights = np.random.default_rng(3).bytes(200_000)
    snap = PolicySnapshot(9, "dqn", 1, 0, "final", {"n": 48613}, weights)
    back = decode(encode(snap), PolicySnapshot)
    assert back.weights == weights and back == snap


def test_snapshot_too_big_refused_on_encode() -> None:
    snap = PolicySnapshot(9, "dqn", 1, 0, "final", {}, bytes(PolicySnapshot.MAX_BYTES))
    with pytest.raises(ProtocolError) as err:
        encode(snap)
    assert err.value.reason == "oversized"


def test_command_of_uses_the_action_table() -> None:
    c = Command.of("train", 1, 8, 0)
    assert (c.left, c.right) == (0.1, 0.05)
    # within 1e-9 of the table is accepted (a float round trip in another language)
    Command("train", 1, 8, 0.1 + 5e-10, 0.05 - 5e-10, 0)


def test_stats_normalises_lists() -> None:
    s = LearnerStats(1, 0, 0, 1, 0, 0, 0, (1, 2), {})  # ints and a tuple are fine
    assert s.recent_returns == [1.0, 2.0] and s.epsilon == 1.0
    assert decode(encode(s), LearnerStats) == s


def test_encode_refuses_non_messages() -> None:
    with pytest.raises(ProtocolError, match="unknown_type"):
        encode("frame")  # type: ignore[arg-type]
    with pytest.raises(TypeError):
        decode(b"", dict)  # type: ignore[type-var]


def test_docs_worked_examples_match_the_encoder() -> None:
    doc = (Path(__file__).parents[2] / "docs" / "PROTOCOL.md").read_text()
    command = encode(Command.of("train", 42, 5, 3))
    snapshot = encode(PolicySnapshot(0, "qtable", 0, -1, "initial", {}, b"\x01\x02\x03\x04"))
    assert len(command) == 144 and command[4:8] == (136).to_bytes(4, "little")
    assert len(snapshot) == 220 and snapshot[4:8] == (208).to_bytes(4, "little")
    assert snapshot[216:] == b"\x01\x02\x03\x04"
    for payload in (command, snapshot):
        for offset in range(0, len(payload), 16):
            if offset in range(0x10, 0x80) and payload is snapshot:
                continue  # elided in the doc
            chunk = payload[offset : offset + 16].hex()
            line = f"{offset:08x}: " + " ".join(chunk[i : i + 4] for i in range(0, len(chunk), 4))
            assert line in doc, line


def test_applied_action_round_trip() -> None:
    for action in (0, 4, 8, None):
        f = frame(applied_action=action)
        header, _ = split(encode(f))
        assert header["applied_action"] == action  # always written, null when unknown
        back = decode(encode(f), Frame)
        assert back.applied_action == action and back == f
    assert frame(applied_action=3) != frame(applied_action=4)
    assert Frame.VERSION == 1  # an added field that old receivers may ignore: no new version
