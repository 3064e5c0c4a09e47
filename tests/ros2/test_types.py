"""CDR round trips of every bridged type through rosbags' deserializer, and the type hashes
against a ROS 2 Jazzy installation's."""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import pytest

from protocol.messages import Frame, SubtaskEvent
from tests.protocol import samples
from tests.ros2.standin import JAZZY_HASHES, STORE
from trackshift.ros2 import types
from trackshift.ros2.convert import image_message, step_message, subtask_message, twist_of_wheels


def frame(**changes: object) -> Frame:
    """The protocol tests' sample frame, on an eval env, with a recognisable image."""
    image = np.arange(1500, dtype=np.uint8).reshape(5, 100, 3)
    fields: dict[str, object] = dict(
        env="eval-r1-c0",
        step=12,
        image=image,
        deviation=41.5,
        pose=(0.1, -0.2, 1.5),
        progress=0.75,
        sim_time=2.4,
        applied_action=4,
    )
    return samples.frame(**{**fields, **changes})


@pytest.mark.parametrize("typename", sorted(JAZZY_HASHES))
def test_standard_type_hashes_are_jazzys(typename: str) -> None:
    assert types.type_hash(typename) == JAZZY_HASHES[typename]


def test_own_types_have_rihs01_hashes_of_their_definitions() -> None:
    step, event = types.type_hash(types.STEP), types.type_hash(types.SUBTASK_EVENT)
    for value in (step, event):
        assert value.startswith("RIHS01_") and len(value) == 71
        int(value[7:], 16)
    assert step != event
    assert types.dds_type_name(types.STEP) == "trackshift_msgs::msg::dds_::Step_"


def test_dds_type_names() -> None:
    assert types.dds_type_name("sensor_msgs/msg/Image") == "sensor_msgs::msg::dds_::Image_"
    with pytest.raises(ValueError, match="not a ROS 2 message type"):
        types.dds_type_name("sensor_msgs/Image")
    with pytest.raises(KeyError, match="unknown ROS 2 type"):
        types.type_hash("nobody_msgs/msg/Nothing")


def test_image_round_trip_keeps_every_pixel() -> None:
    f = frame()
    payload = types.serialize(image_message(f), types.IMAGE)
    assert payload[:4] == b"\x00\x01\x00\x00"  # CDR, little endian
    back = STORE.deserialize_cdr(payload, types.IMAGE)  # the library, not our wrapper
    assert (back.height, back.width, back.encoding, back.step) == (5, 100, "rgb8", 300)
    assert np.array_equal(np.asarray(back.data).reshape(5, 100, 3), f.image)
    assert (back.header.stamp.sec, back.header.stamp.nanosec) == (2, 400_000_000)
    assert back.header.frame_id == "camera"


@pytest.mark.parametrize("deviation", [41.5, None])
def test_step_round_trip(deviation: float | None) -> None:
    f = frame(deviation=deviation, terminated=deviation is None)
    back = types.deserialize(types.serialize(step_message(f), types.STEP), types.STEP, 4096)
    assert (back.env, back.seq, back.step, back.subtask) == ("eval-r1-c0", 7, 12, 1)
    assert (back.episode, back.episode_step, back.reward) == (2, 3, 0.25)
    assert back.line_found is (deviation is not None)
    assert back.deviation == deviation if deviation is not None else math.isnan(back.deviation)
    assert (back.terminated, back.truncated, back.first, back.subtask_end) == (
        deviation is None,
        False,
        False,
        False,
    )
    assert (back.applied_action, back.x, back.y, back.heading, back.progress) == (
        4,
        0.1,
        -0.2,
        1.5,
        0.75,
    )
    first = step_message(frame(first=True, reward=0.0, applied_action=None))
    assert (
        types.deserialize(types.serialize(first, types.STEP), types.STEP, 4096).applied_action == -1
    )


def test_subtask_event_round_trip() -> None:
    event = SubtaskEvent(
        env="train",
        kind="start",
        index=1,
        track="straight",
        steps=10_000,
        overrides={"scene": "inverted", "gain": [1, 2]},
        at_step=10_000,
        count=6,
    )
    payload = types.serialize(subtask_message(event), types.SUBTASK_EVENT)
    back = own_store().deserialize_cdr(payload, types.SUBTASK_EVENT)
    assert (back.env, back.kind, back.index, back.track) == ("train", "start", 1, "straight")
    assert (back.steps, back.at_step, back.count) == (10_000, 10_000, 6)
    assert back.overrides_json == '{"gain":[1,2],"scene":"inverted"}'


def own_store() -> Any:
    """rosbags' store with the project's .msg files, registered here from the files."""
    from importlib import resources

    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    store = get_typestore(Stores.ROS2_JAZZY)
    for name in ("Step", "SubtaskEvent"):
        text = (resources.files("trackshift.ros2") / "msg" / f"{name}.msg").read_text()
        store.register(get_types_from_msg(text, f"trackshift_msgs/msg/{name}"))
    return store


def test_twist_round_trip() -> None:
    payload = types.serialize(twist_of_wheels(0.05, 0.1), types.TWIST)
    back = STORE.deserialize_cdr(payload, types.TWIST)
    assert back.linear.x == pytest.approx(0.075)
    assert back.angular.z == pytest.approx(0.05 / 0.09)


@pytest.mark.parametrize(
    "payload", [b"", b"\x00\x01\x00\x00", b"\x00\x01\x00\x00" + b"\xff" * 8, b"junk" * 3]
)
def test_deserialize_refuses_what_is_not_cdr_of_the_type(payload: bytes) -> None:
    with pytest.raises(types.CdrError):
        types.deserialize(payload, types.IMAGE, 1 << 20)


def test_deserialize_refuses_an_oversized_payload_before_reading_it() -> None:
    payload = types.serialize(image_message(frame()), types.IMAGE)
    with pytest.raises(types.CdrError, match="more than the 100 accepted"):
        types.deserialize(payload, types.IMAGE, 100)
