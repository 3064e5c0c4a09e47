"""How rmw_zenoh names ROS 2 things on Zenoh: topic keys, liveliness tokens, QoS, attachments.

The formats are those of rmw_zenoh's design document (ros2/rmw_zenoh, docs/design.md, as of its
Jazzy releases); docs/ROS2.md restates them with worked examples, which the tests check:

- data: ``<domain_id>/<topic without its leading slash>/<DDS type name>/<RIHS01 type hash>``,
  e.g. ``0/chatter/std_msgs::msg::dds_::String_/RIHS01_df66...``;
- a node's liveliness token:
  ``@ros2_lv/<domain_id>/<zid>/<node_id>/<node_id>/NN/<enclave>/<namespace>/<node_name>``;
- a publisher's (``MP``) or subscription's (``MS``):
  ``@ros2_lv/<domain_id>/<zid>/<node_id>/<entity_id>/<kind>/<enclave>/<namespace>/<node_name>/``
  ``<topic>/<DDS type name>/<type hash>/<qos>``, names "mangled" (every ``/`` -> ``%``, an empty
  one ``%``);
- each sample's attachment: sequence number (int64 LE), source timestamp (int64 LE, ns since
  the Unix epoch), the GID's length (one byte, 16) and the 16-byte publisher GID.

Pure functions: no Zenoh here.
"""

from __future__ import annotations

import hashlib
import re
import struct
from dataclasses import dataclass
from typing import Final, Literal

from trackshift.ros2.types import dds_type_name, type_hash

ADMIN_SPACE: Final[str] = "@ros2_lv"
"""First chunk of every rmw_zenoh liveliness token (a Zenoh hermetic namespace: ``*`` and ``**``
never match it)."""
MAX_DOMAIN_ID: Final[int] = 232
"""Largest ``ROS_DOMAIN_ID`` ROS 2 accepts."""
EntityKind = Literal["MP", "MS"]
"""A message publisher (``MP``) or subscription (``MS``); nodes are ``NN``."""

# rmw/types.h's enum values, as qos_to_keyexpr writes them.
RELIABLE: Final[int] = 1
BEST_EFFORT: Final[int] = 2
TRANSIENT_LOCAL: Final[int] = 1
VOLATILE: Final[int] = 2
KEEP_LAST: Final[int] = 1
KEEP_ALL: Final[int] = 2
RMW_ZENOH_DEFAULT_DEPTH: Final[int] = 42
"""The depth rmw_zenoh takes as its default (a field equal to a default is written empty)."""

_TOKEN_RE: Final = re.compile(r"[A-Za-z_][A-Za-z0-9_]*")
_ATTACHMENT: Final = struct.Struct("<qqB16s")
GID_SIZE: Final[int] = 16
"""Bytes of a publisher GID."""


@dataclass(frozen=True)
class Qos:
    """The QoS fields rmw_zenoh encodes in a token; the default is ROS 2's default profile
    (``rmw_qos_profile_default``: reliable, volatile, keep last 10), what ``ros2 topic pub`` and
    most nodes use."""

    reliability: int = RELIABLE
    """``RELIABLE`` (1) or ``BEST_EFFORT`` (2)."""
    durability: int = VOLATILE
    """``TRANSIENT_LOCAL`` (1) or ``VOLATILE`` (2)."""
    history: int = KEEP_LAST
    """``KEEP_LAST`` (1) or ``KEEP_ALL`` (2)."""
    depth: int = 10
    """Samples kept with ``KEEP_LAST``."""

    def keyexpr(self) -> str:
        """The token's QoS chunk, as rmw_zenoh's ``qos_to_keyexpr`` writes it:
        ``<reliability>:<durability>:<history>,<depth>:<deadline s>,<ns>:<lifespan s>,<ns>:``
        ``<liveliness>,<lease s>,<ns>``, each field empty when it equals rmw_zenoh's default
        (reliable, volatile, keep last 42, infinite durations, automatic liveliness). The
        default profile is ``::,10:,:,:,,``."""

        def field(value: int, default: int) -> str:
            return "" if value == default else str(value)

        return ":".join(
            (
                field(self.reliability, RELIABLE),
                field(self.durability, VOLATILE),
                f"{field(self.history, KEEP_LAST)},{field(self.depth, RMW_ZENOH_DEFAULT_DEPTH)}",
                ",",  # deadline: infinite
                ",",  # lifespan: infinite
                ",,",  # liveliness automatic, lease infinite
            )
        )


def check_domain_id(value: int) -> int:
    """``value`` if it is a ROS domain id (0 .. `MAX_DOMAIN_ID`), else `ValueError`."""
    if isinstance(value, bool) or not isinstance(value, int) or not 0 <= value <= MAX_DOMAIN_ID:
        raise ValueError(f"ROS domain id must be an int in 0..{MAX_DOMAIN_ID}, got {value!r}")
    return value


def check_name(name: str, what: str) -> str:
    """``name`` if it is a fully qualified ROS 2 name (``/a/b``: tokens of letters, digits and
    ``_`` not starting with a digit, no empty token, no trailing ``/``), else `ValueError`.

    :param name: a topic name or a namespace (``/`` alone is the root namespace).
    :param what: what it is, for the error.
    """
    if name == "/" and what == "namespace":
        return name
    tokens = name.split("/")
    if not name.startswith("/") or not all(_TOKEN_RE.fullmatch(t) for t in tokens[1:]):
        raise ValueError(
            f"{what} {name!r} is not a fully qualified ROS 2 name: '/' then tokens of letters, "
            "digits and '_' (not starting with a digit), separated by '/'"
        )
    return name


def check_node_name(name: str) -> str:
    """``name`` if it is a ROS 2 node name (one token), else `ValueError`."""
    if not _TOKEN_RE.fullmatch(name):
        raise ValueError(f"node name {name!r}: letters, digits and '_', not starting with a digit")
    return name


def mangle(name: str) -> str:
    """A name as a token chunk: every ``/`` becomes ``%``; an empty name is ``%``."""
    return name.replace("/", "%") if name else "%"


def topic_key(domain_id: int, topic: str, typename: str) -> str:
    """The key expression of a topic's data, e.g.
    ``0/chatter/std_msgs::msg::dds_::String_/RIHS01_df66...``.

    :param domain_id: the ROS domain id.
    :param topic: the fully qualified topic name (``/chatter``, ``/robot1/chatter``).
    :param typename: the ROS 2 type, ``<package>/msg/<Name>``.
    """
    check_domain_id(domain_id)
    check_name(topic, "topic")
    return f"{domain_id}/{topic[1:]}/{dds_type_name(typename)}/{type_hash(typename)}"


@dataclass(frozen=True)
class NodeIdentity:
    """Who a set of tokens belongs to: one ROS 2 node of one Zenoh session."""

    domain_id: int
    """The ROS domain id."""
    zid: str
    """The Zenoh session's id as its text (``str(session.info.zid())``: lowercase hex)."""
    name: str
    """The node's name (``ros2 node list`` shows ``<namespace>/<name>``)."""
    namespace: str = "/"
    """The node's namespace, fully qualified; ``/`` for none."""
    node_id: int = 0
    """The node's id within the session (rmw_zenoh counts entities of a context from 0)."""
    enclave: str = ""
    """The SROS enclave; empty when unset (written ``%``)."""

    def __post_init__(self) -> None:
        check_domain_id(self.domain_id)
        check_node_name(self.name)
        check_name(self.namespace, "namespace")
        if not re.fullmatch(r"[0-9a-f]{1,32}", self.zid):
            raise ValueError(f"zid {self.zid!r}: expected 1-32 lowercase hex digits")

    def _prefix(self, entity_id: int, kind: str) -> str:
        ns = "%" if self.namespace == "/" else mangle(self.namespace)
        return (
            f"{ADMIN_SPACE}/{self.domain_id}/{self.zid}/{self.node_id}/{entity_id}/{kind}/"
            f"{mangle(self.enclave)}/{ns}/{self.name}"
        )

    def node_token(self) -> str:
        """The node's own token, e.g. ``@ros2_lv/0/<zid>/0/0/NN/%/%/trackshift_bridge``."""
        return self._prefix(self.node_id, "NN")

    def entity_token(
        self, entity_id: int, kind: EntityKind, topic: str, typename: str, qos: Qos = Qos()
    ) -> str:
        """A publisher's or subscription's token.

        :param entity_id: its id within the session (distinct from the node's and each other's).
        :param kind: ``MP`` (publisher) or ``MS`` (subscription).
        :param topic: the fully qualified topic name.
        :param typename: the ROS 2 type.
        :param qos: its QoS.
        """
        if entity_id == self.node_id or entity_id < 0:
            raise ValueError(f"entity id {entity_id} must be >= 0 and not the node's")
        check_name(topic, "topic")
        return (
            f"{self._prefix(entity_id, kind)}/{mangle(topic)}/{dds_type_name(typename)}/"
            f"{type_hash(typename)}/{qos.keyexpr()}"
        )


def gid_of(token: str) -> bytes:
    """A publisher's 16-byte GID, derived from its (unique) liveliness token."""
    return hashlib.sha256(token.encode()).digest()[:GID_SIZE]


def attachment(sequence_number: int, timestamp_ns: int, gid: bytes) -> bytes:
    """The 33-byte attachment rmw_zenoh puts on each sample.

    :param sequence_number: the publisher's count of samples, from 1.
    :param timestamp_ns: the source time, ns since the Unix epoch.
    :param gid: the publisher's 16-byte GID.
    """
    if len(gid) != GID_SIZE:
        raise ValueError(f"a GID has {GID_SIZE} bytes, got {len(gid)}")
    return _ATTACHMENT.pack(sequence_number, timestamp_ns, GID_SIZE, gid)


def parse_attachment(data: bytes) -> tuple[int, int, bytes]:
    """(sequence number, source timestamp in ns, GID) of an attachment; `ValueError` when it is
    not one."""
    if len(data) != _ATTACHMENT.size:
        raise ValueError(f"an attachment has {_ATTACHMENT.size} bytes, got {len(data)}")
    seq, stamp, size, gid = _ATTACHMENT.unpack(data)
    if size != GID_SIZE:
        raise ValueError(f"attachment GID length {size}, expected {GID_SIZE}")
    return seq, stamp, gid
