"""Every class of bad input is rejected with its reason code, and only with ProtocolError."""

from __future__ import annotations

import json
import math
from typing import Any

import pytest

from protocol.codec import MAX_HEADER_BYTES, RejectCounter, decode, encode, try_decode
from protocol.errors import ProtocolError
from protocol.messages import (
    Command,
    EnvControl,
    EvalResult,
    Frame,
    LearnerStats,
    Message,
    PolicyAnnounce,
    PolicySnapshot,
    SubtaskEvent,
)
from tests.protocol.samples import frame, raw, raw_text, samples, split

SAMPLES = samples()
NULLABLE = {"deviation", "loss", "applied_action"}


def reason_of(payload: bytes, expected: type[Message]) -> str:
    with pytest.raises(ProtocolError) as err:
        decode(payload, expected)
    return err.value.reason


def with_field(msg: Message, name: str, value: Any) -> bytes:
    header, blobs = split(encode(msg))
    header[name] = value
    return raw(header, blobs)


def with_literal(msg: Message, name: str, literal: str) -> bytes:
    """Put a JSON literal (e.g. 1e400) that json.dumps never writes into field ``name``."""
    header, blobs = split(encode(msg))
    header[name] = "__LITERAL__"
    return raw_text(json.dumps(header).replace('"__LITERAL__"', literal), blobs)


def _fields(kind: type) -> list[tuple[Message, str]]:
    out = []
    for msg in SAMPLES:
        header, _ = split(encode(msg))
        out += [(msg, n) for n, v in header.items() if type(v) is kind and n not in ("schema", "v")]
    return out


def _ids(case: tuple[Message, str]) -> str:
    return f"{type(case[0]).__name__}.{case[1]}"


# --- framing ---------------------------------------------------------------------------------
@pytest.mark.parametrize("msg", SAMPLES, ids=lambda m: type(m).__name__)
def test_truncated_at_every_cut(msg: Message) -> None:
    payload = encode(msg)
    step = max(1, len(payload) // 400)  # every byte for small messages, ~400 cuts for big ones
    cuts = [*range(0, len(payload), step), len(payload) - 1]
    for cut in cuts:
        assert reason_of(payload[:cut], type(msg)) == "truncated", cut


@pytest.mark.parametrize("bad", [b"XSHF", b"tshf", b"\x00\x00\x00\x00", b"TSH\x00", b'{"sc'])
def test_bad_magic(bad: bytes) -> None:
    payload = bad + encode(frame())[4:]
    assert reason_of(payload, Frame) == "bad_magic"
    assert reason_of(bad[:3] + b"x", Frame) in ("bad_magic", "truncated")


def test_oversized_rejected_before_parsing() -> None:
    assert reason_of(b"garbage" * 2000, Frame) == "oversized"  # not even the magic is looked at
    assert reason_of(b"\x00" * (Command.MAX_BYTES + 1), Command) == "oversized"
    # a frame-sized payload is fine for a snapshot but a snapshot-sized one is not for a frame
    big = encode(PolicySnapshot(1, "dqn", 0, 0, "final", {}, bytes(200_000)))
    assert reason_of(big, Frame) == "oversized"
    assert decode(big, PolicySnapshot).weights == bytes(200_000)


def test_oversized_header_length() -> None:
    payload = b"TSHF" + (MAX_HEADER_BYTES + 1).to_bytes(4, "little") + b"{}"
    assert reason_of(payload, PolicySnapshot) == "oversized"
    assert reason_of(b"TSHF\xff\xff\xff\xff{}", Frame) == "oversized"


def test_trailing_bytes() -> None:
    assert reason_of(encode(frame()) + b"\x00", Frame) == "trailing_bytes"
    assert reason_of(encode(Command.of("e", 1, 1, 1)) + b"x", Command) == "trailing_bytes"


@pytest.mark.parametrize(
    "text",
    [
        b"not json",
        b"\xff\xfe{}",  # not UTF-8
        b"[1, 2]",  # not an object
        b'"frame"',
        b"[" * 3000 + b"]" * 3000,  # deep nesting
        b'{"schema": "trackshift.frame", "v": ' + b"9" * 5000 + b"}",  # huge int (> 4300 digits)
        '{"schema": "trackshift.frame"}'.encode("utf-16"),
    ],
)
def test_bad_header(text: bytes) -> None:
    assert reason_of(raw_text(text), Frame) == "bad_header"


# --- schema and version ------------------------------------------------------------------------
def test_wrong_schema() -> None:
    assert reason_of(encode(Command.of("e", 1, 1, 1)), Frame) == "wrong_schema"
    assert reason_of(encode(frame()), Command) == "wrong_schema"
    for schema in (None, 3, "trackshift.nothing", "", ["trackshift.frame"]):
        assert reason_of(with_field(frame(), "schema", schema), Frame) == "wrong_schema"
    header, blobs = split(encode(frame()))
    del header["schema"]
    assert reason_of(raw(header, blobs), Frame) == "wrong_schema"


@pytest.mark.parametrize("version", [0, 2, -1, "1", 1.0, True, None, [1]])
def test_wrong_version(version: object) -> None:
    assert reason_of(with_field(frame(), "v", version), Frame) == "wrong_version"


def test_missing_version() -> None:
    header, blobs = split(encode(frame()))
    del header["v"]
    assert reason_of(raw(header, blobs), Frame) == "wrong_version"


# --- blobs: dtype, shape, layout ----------------------------------------------------------------
def _frame_with_blob(**entry: Any) -> bytes:
    header, blobs = split(encode(frame()))
    header["blobs"][0].update(entry)
    nbytes = header["blobs"][0]["nbytes"]
    size = nbytes if type(nbytes) is int and nbytes > 0 else len(blobs)
    return raw(header, (blobs * 8)[:size])


@pytest.mark.parametrize(
    "entry",
    [
        {"dtype": "int8"},
        {"dtype": "uint16", "nbytes": 3000},
        {"dtype": "float32", "nbytes": 6000},
        {"shape": [100, 5, 3]},
        {"shape": [5, 100, 3, 1]},
        {"shape": [1500]},
        {"shape": [5, 100, 4], "nbytes": 2000},
        {"shape": [5, 99, 3], "nbytes": 1485},
    ],
)
def test_wrong_dtype_or_shape(entry: dict[str, Any]) -> None:
    assert reason_of(_frame_with_blob(**entry), Frame) == "bad_field:image"


@pytest.mark.parametrize(
    "entry",
    [
        {"nbytes": 1499},
        {"offset": 8},
        {"offset": -1},
        {"dtype": "complex64"},
        {"dtype": None},
        {"shape": [5, -100, 3]},
        {"shape": "5,100,3"},
        {"shape": [5.0, 100, 3]},
        {"name": 3},
        {"nbytes": "1500"},
    ],
)
def test_bad_blob_table(entry: dict[str, Any]) -> None:
    assert reason_of(_frame_with_blob(**entry), Frame) == "bad_blobs"


def test_bad_blob_lists() -> None:
    header, blobs = split(encode(frame()))
    for value in (None, {}, "image", [None], [[]]):
        header["blobs"] = value
        assert reason_of(raw(header, blobs), Frame) in ("bad_blobs", "trailing_bytes")
    header["blobs"] = []
    assert reason_of(raw(header), Frame) == "missing_field:image"
    entry = split(encode(frame()))[0]["blobs"][0]
    header["blobs"] = [entry, dict(entry, offset=1500)]
    assert reason_of(raw(header, blobs * 2), Frame) == "bad_blobs"  # duplicate name


def test_blob_past_the_end_is_truncated() -> None:
    header, blobs = split(encode(frame()))
    header["blobs"][0]["nbytes"] = 1500
    assert reason_of(raw(header, blobs[:-1]), Frame) == "truncated"


# --- fields: presence, type, finiteness, range --------------------------------------------------
MISSING = [
    (m, n)
    for m in SAMPLES
    for n in split(encode(m))[0]
    if n not in ("schema", "v", "blobs") and n not in type(m).OPTIONAL
]


@pytest.mark.parametrize("case", MISSING, ids=_ids)
def test_missing_field(case: tuple[Message, str]) -> None:
    msg, name = case
    header, blobs = split(encode(msg))
    del header[name]
    assert reason_of(raw(header, blobs), type(msg)) == f"missing_field:{name}"


@pytest.mark.parametrize("case", _fields(float), ids=_ids)
def test_not_finite_in_every_float(case: tuple[Message, str]) -> None:
    msg, name = case
    for value in (math.nan, math.inf, -math.inf):
        assert reason_of(with_field(msg, name, value), type(msg)) == f"not_finite:{name}"
    for literal in ("1e400", "-1e999"):
        assert reason_of(with_literal(msg, name, literal), type(msg)) == f"not_finite:{name}"


@pytest.mark.parametrize(
    ("msg", "name"),
    [(frame(), "pose"), (SAMPLES[8], "recent_returns")],
    ids=["pose", "recent_returns"],
)
def test_not_finite_inside_float_lists(msg: Message, name: str) -> None:
    header, _ = split(encode(msg))
    for i in range(len(header[name])):
        for value in (math.nan, math.inf):
            bad = list(header[name])
            bad[i] = value
            assert reason_of(with_field(msg, name, bad), type(msg)) == f"not_finite:{name}"


@pytest.mark.parametrize(
    ("index", "name"), [(3, "overrides"), (4, "overrides"), (7, "metadata"), (10, "setting")]
)
def test_not_finite_inside_json_objects(index: int, name: str) -> None:
    msg = SAMPLES[index]
    header, _ = split(encode(msg))
    value = dict(header[name], extra={"deep": [1, math.nan]})
    assert reason_of(with_field(msg, name, value), type(msg)) == f"not_finite:{name}"


@pytest.mark.parametrize("case", _fields(int), ids=_ids)
def test_int_fields_refuse_other_types(case: tuple[Message, str]) -> None:
    msg, name = case
    values: list[object] = [1.5, 1.0, True, "1", [1], {}]
    if name not in NULLABLE:
        values.append(None)
    for value in values:
        assert reason_of(with_field(msg, name, value), type(msg)) == f"bad_field:{name}"
    assert reason_of(with_field(msg, name, 2**63), type(msg)) == f"bad_field:{name}"


@pytest.mark.parametrize("case", _fields(bool), ids=_ids)
def test_bool_fields_refuse_other_types(case: tuple[Message, str]) -> None:
    msg, name = case
    for value in (1, 0, "true", None, 1.0):
        assert reason_of(with_field(msg, name, value), type(msg)) == f"bad_field:{name}"


@pytest.mark.parametrize("case", _fields(str), ids=_ids)
def test_str_fields_refuse_other_types(case: tuple[Message, str]) -> None:
    msg, name = case
    for value in (1, None, ["a"], True):
        assert reason_of(with_field(msg, name, value), type(msg)) == f"bad_field:{name}"


@pytest.mark.parametrize("case", _fields(float), ids=_ids)
def test_float_fields_refuse_other_types(case: tuple[Message, str]) -> None:
    msg, name = case
    values: list[object] = ["1.0", True, [1.0], {}]
    if name not in NULLABLE:
        values.append(None)
    for value in values:
        assert reason_of(with_field(msg, name, value), type(msg)) == f"bad_field:{name}"


@pytest.mark.parametrize("case", _fields(dict), ids=_ids)
def test_dict_fields_refuse_other_types(case: tuple[Message, str]) -> None:
    msg, name = case
    for value in ([], "x", 1, None):
        assert reason_of(with_field(msg, name, value), type(msg)) == f"bad_field:{name}"


@pytest.mark.parametrize(
    ("name", "value"),
    [
        ("reward", 0.5000001),
        ("reward", -1.0000001),
        ("reward", 7.0),
        ("deviation", -0.001),
        ("deviation", 100.001),
        ("sim_time", -0.2),
        ("seq", -1),
        ("step", -1),
        ("episode_step", -5),
        ("env", "a/b"),
        ("env", "*"),
        ("env", ""),
        ("pose", [1.0, 2.0]),
        ("pose", [1.0, 2.0, 3.0, 4.0]),
        ("pose", "1,2,3"),
    ],
)
def test_frame_ranges(name: str, value: object) -> None:
    assert reason_of(with_field(frame(), name, value), Frame) == f"bad_field:{name}"
    with pytest.raises(ProtocolError):
        frame(**{name: value})  # construction refuses the same


def test_frame_edges_accepted() -> None:
    for reward in (-1.0, 0.5):
        frame(reward=reward)
    for deviation in (0.0, 100.0, None):
        frame(deviation=deviation)


def test_first_frame_carries_zero_reward() -> None:
    frame(first=True, reward=0.0)
    with pytest.raises(ProtocolError, match="bad_field:reward"):
        frame(first=True, reward=0.25)


def test_frame_flag_invariants() -> None:
    for flag in ("terminated", "truncated"):
        with pytest.raises(ProtocolError, match="bad_field:first"):
            frame(first=True, reward=0.0, **{flag: True})
        frame(subtask_end=True, **{flag: True})
    with pytest.raises(ProtocolError, match="bad_field:subtask_end"):
        frame(subtask_end=True)
    header, blobs = split(encode(frame(truncated=True, subtask_end=True)))
    header["truncated"] = False
    assert reason_of(raw(header, blobs), Frame) == "bad_field:subtask_end"


@pytest.mark.parametrize("action", [-1, 9, 100])
def test_out_of_range_action(action: int) -> None:
    good = Command.of("train", 1, 4, 0)
    assert reason_of(with_field(good, "action", action), Command) == "bad_field:action"
    with pytest.raises(ProtocolError, match="bad_field:action"):
        Command.of("train", 1, action, 0)


@pytest.mark.parametrize(
    ("action", "left", "right", "reason"),
    [
        (4, 0.05, 0.1, "bad_field:left"),  # action 4 is (0, 0.1)
        (4, 0.0, 0.05, "bad_field:right"),
        (0, 0.0, 1e-8, "bad_field:right"),  # more than 1e-9 off
        (2, 0.1 + 2e-9, 0.1, "bad_field:left"),
        (8, 0.05, 0.1, "bad_field:left"),  # left/right swapped
    ],
)
def test_wheel_speeds_must_match_action(
    action: int, left: float, right: float, reason: str
) -> None:
    good = Command.of("train", 1, action, 0)
    header, _ = split(encode(good))
    header.update(left=left, right=right)
    assert reason_of(raw(header), Command) == reason
    with pytest.raises(ProtocolError, match=reason):
        Command("train", 1, action, left, right, 0)


@pytest.mark.parametrize(
    ("msg", "name", "value"),
    [
        (SAMPLES[3], "kind", "middle"),
        (SAMPLES[4], "op", "reopen"),
        (SAMPLES[4], "seed", -1),
        (SAMPLES[6], "reason", "whenever"),
        (SAMPLES[6], "subtask", -2),
        (SAMPLES[6], "kind", ""),
        (SAMPLES[8], "epsilon", 1.01),
        (SAMPLES[8], "epsilon", -0.01),
        (SAMPLES[8], "steps_per_s", -1.0),
        (SAMPLES[8], "rejected", {"bad_magic": -1}),
        (SAMPLES[8], "rejected", {"bad_magic": 1.5}),
        (SAMPLES[8], "recent_returns", "1,2"),
        (SAMPLES[10], "action_counts", [0] * 8),
        (SAMPLES[10], "action_counts", [0] * 10),
        (SAMPLES[10], "action_counts", [0] * 8 + [-1]),
        (SAMPLES[10], "action_counts", [0] * 8 + [0.5]),
        (SAMPLES[10], "setting", {"overrides": {}}),
        (SAMPLES[10], "setting", {"track": 3}),
    ],
    ids=lambda x: x if isinstance(x, str) else "",
)
def test_other_ranges(msg: Message, name: str, value: object) -> None:
    assert reason_of(with_field(msg, name, value), type(msg)) == f"bad_field:{name}"


def test_json_objects_must_be_plain_json() -> None:
    with pytest.raises(ProtocolError, match="bad_field:overrides"):
        SubtaskEvent("e", "start", 0, "t", 1, {1: "non-str key"}, 0, 1)  # type: ignore[dict-item]
    with pytest.raises(ProtocolError, match="bad_field:overrides"):
        EnvControl("open", "e", "t", {"x": object()}, 1)
    deep: dict[str, Any] = {}
    node = deep
    for _ in range(20):
        node["a"] = {}
        node = node["a"]
    with pytest.raises(ProtocolError, match="bad_field:metadata"):
        PolicySnapshot(1, "q", 0, 0, "final", deep, b"")


def test_construction_checks_types_too() -> None:
    with pytest.raises(ProtocolError, match="bad_field:weights"):
        PolicySnapshot(1, "q", 0, 0, "final", {}, "weights")  # type: ignore[arg-type]
    with pytest.raises(ProtocolError, match="bad_field:image"):
        frame(image=[[0]])
    with pytest.raises(ProtocolError, match="not_finite:loss"):
        LearnerStats(1, 0, 0, 0.5, math.nan, 0.0, 0, [], {})
    with pytest.raises(ProtocolError, match="bad_field:version"):
        PolicyAnnounce(-1, "q", 0, 0, "final")
    with pytest.raises(ProtocolError, match="bad_field:eval_steps"):
        EvalResult(0, 0, {"track": "t"}, -1, 0.0, 0, 0.0, 0.0, [0] * 9)


# --- Frame.applied_action: optional on the wire, an action index or null ---------------------
@pytest.mark.parametrize("value", [9, -1, 100, 2**63, 4.0, 2.5, "3", True, False, [1], {"a": 1}])
def test_applied_action_hostile_values_rejected(value: object) -> None:
    assert reason_of(with_field(frame(), "applied_action", value), Frame) == (
        "bad_field:applied_action"
    )
    with pytest.raises(ProtocolError, match="bad_field:applied_action"):
        frame(applied_action=value)


def test_applied_action_hostile_values_are_counted_not_fatal() -> None:
    counter = RejectCounter("test")
    for value in (9, -1, 1.5, "x"):
        assert try_decode(with_field(frame(), "applied_action", value), Frame, "k", counter) is None
    assert counter.as_dict() == {"bad_field:applied_action": 4}


def test_applied_action_nan_is_not_an_action() -> None:
    assert reason_of(with_literal(frame(), "applied_action", "NaN"), Frame) == (
        "bad_field:applied_action"
    )


def test_applied_action_not_on_a_first_frame() -> None:
    first = frame(first=True, reward=0.0)
    assert first.applied_action is None
    assert reason_of(with_field(first, "applied_action", 3), Frame) == "bad_field:applied_action"


def test_frame_without_applied_action_decodes_as_unknown() -> None:
    """A frame from a sender that predates the field (same version, field absent) decodes."""
    header, blobs = split(encode(frame()))
    del header["applied_action"]
    old = decode(raw(header, blobs), Frame)
    assert old.applied_action is None
    assert old == frame(applied_action=None)
