"""The ROS 2 message types the bridge speaks, their CDR and their type hashes, through rosbags.

Serialisation is rosbags' (its CDR serializer and the ROS 2 Jazzy type store), never by hand.
The project's own types (``trackshift_msgs/msg/Step`` and ``SubtaskEvent``) are the ``.msg``
files beside this module, registered into a copy of that store; their RIHS01 type hashes come
from rosbags' implementation of REP-2016, which the tests check against the values a Jazzy
installation prints for the standard types.
"""

from __future__ import annotations

import functools
from importlib import resources
from typing import Any, Final

try:
    from rosbags.serde import SerdeError
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore
    from rosbags.typesys.store import Typestore
except ImportError as exc:  # pragma: no cover - the extra is installed wherever tests run
    raise ImportError("the ROS 2 bridge needs rosbags: pip install 'trackshift[ros2]'") from exc

IMAGE: Final[str] = "sensor_msgs/msg/Image"
"""A camera image (out: a run's frames; in: a robot's camera)."""
TWIST: Final[str] = "geometry_msgs/msg/Twist"
"""A velocity command (out: a run's commands; in: what the robot is told to do)."""
STEP: Final[str] = "trackshift_msgs/msg/Step"
"""A frame's reward, deviation and episode flags (``msg/Step.msg``)."""
SUBTASK_EVENT: Final[str] = "trackshift_msgs/msg/SubtaskEvent"
"""A sub-task event (``msg/SubtaskEvent.msg``)."""
OWN_TYPES: Final[tuple[str, ...]] = (STEP, SUBTASK_EVENT)
"""The project's own types, each defined by ``msg/<Name>.msg``."""
BRIDGED: Final[tuple[str, ...]] = (IMAGE, TWIST, STEP, SUBTASK_EVENT)
"""Every type the bridge puts on or takes from a ROS 2 topic."""


class CdrError(ValueError):
    """A payload is not a valid CDR encoding of the expected type (or is too long)."""


def _msg_text(typename: str) -> str:
    name = typename.rsplit("/", 1)[1]
    return (resources.files("trackshift.ros2") / "msg" / f"{name}.msg").read_text("utf-8")


@functools.cache
def typestore() -> Typestore:
    """ROS 2 Jazzy's standard types and the project's own, registered once per process."""
    store = get_typestore(Stores.ROS2_JAZZY)
    for typename in OWN_TYPES:
        store.register(get_types_from_msg(_msg_text(typename), typename))
    return store


def message_class(typename: str) -> Any:
    """The dataclass rosbags generated for ``typename`` (e.g. ``sensor_msgs/msg/Image``).

    :param typename: a ROS 2 type name, ``<package>/msg/<Name>``.
    """
    try:
        return typestore().types[typename]
    except KeyError:
        raise KeyError(f"unknown ROS 2 type {typename!r}") from None


def dds_type_name(typename: str) -> str:
    """The type's name as rmw_zenoh puts it in key expressions, DDS style:
    ``sensor_msgs/msg/Image`` -> ``sensor_msgs::msg::dds_::Image_``.

    :param typename: ``<package>/msg/<Name>``; `ValueError` for any other shape.
    """
    parts = typename.split("/")
    if len(parts) != 3 or parts[1] != "msg" or not all(parts):
        raise ValueError(f"not a ROS 2 message type name (<package>/msg/<Name>): {typename!r}")
    package, _, name = parts
    return f"{package}::msg::dds_::{name}_"


def type_hash(typename: str) -> str:
    """The type's REP-2016 hash, ``RIHS01_<64 hex digits>``, as rosidl computes it.

    :param typename: a type the store knows (`BRIDGED`, or any standard Jazzy type).
    """
    message_class(typename)  # a clear KeyError for an unknown type
    return typestore().hash_rihs01(typename)


def serialize(message: object, typename: str) -> bytes:
    """The CDR payload of ``message`` (little endian, with its 4-byte encapsulation header), as
    rmw_zenoh puts it on the wire.

    :param message: an instance of `message_class` (``typename``).
    :param typename: its ROS 2 type name.
    """
    return bytes(typestore().serialize_cdr(message, typename))


def deserialize(payload: bytes, typename: str, max_bytes: int) -> Any:
    """Decode a CDR payload of ``typename``; `CdrError` for anything that is not one.

    :param payload: the bytes that arrived.
    :param typename: the type the key expression names.
    :param max_bytes: the longest payload accepted (checked before anything is read).
    """
    if len(payload) > max_bytes:
        raise CdrError(f"{typename}: {len(payload)} bytes, more than the {max_bytes} accepted")
    try:
        return typestore().deserialize_cdr(payload, typename)
    except (SerdeError, ValueError, IndexError, UnicodeDecodeError) as exc:
        raise CdrError(f"{typename}: not a CDR payload of this type: {exc}") from None
