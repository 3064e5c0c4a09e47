"""rmw_zenoh's key expressions, liveliness tokens, QoS chunk and attachment, checked on the worked
examples of its design document (ros2/rmw_zenoh, docs/design.md; restated in docs/ROS2.md)."""

from __future__ import annotations

import pytest

from trackshift.ros2 import graph
from trackshift.ros2.graph import NodeIdentity, Qos

STRING = "std_msgs::msg::dds_::String_"
STRING_HASH = "RIHS01_df668c740482bbd48fb39d76a70dfd4bd59db1288021743503259e948f6b1a18"


def test_topic_keys_of_the_design_document() -> None:
    assert (
        graph.topic_key(0, "/chatter", "std_msgs/msg/String") == f"0/chatter/{STRING}/{STRING_HASH}"
    )
    assert (
        graph.topic_key(0, "/robot1/chatter", "std_msgs/msg/String")
        == f"0/robot1/chatter/{STRING}/{STRING_HASH}"
    )


def test_tokens_of_the_design_document() -> None:
    listener = NodeIdentity(domain_id=2, zid="aac3178e146ba6f1fc6e6a4085e77f21", name="listener")
    assert (
        listener.node_token() == "@ros2_lv/2/aac3178e146ba6f1fc6e6a4085e77f21/0/0/NN/%/%/listener"
    )
    assert listener.entity_token(10, "MS", "/chatter", "std_msgs/msg/String") == (
        f"@ros2_lv/2/aac3178e146ba6f1fc6e6a4085e77f21/0/10/MS/%/%/listener/%chatter/{STRING}/"
        f"{STRING_HASH}/::,10:,:,:,,"
    )
    talker = NodeIdentity(domain_id=2, zid="8b20917502ee955ac4476e0266340d5c", name="talker")
    assert talker.entity_token(10, "MP", "/chatter", "std_msgs/msg/String", Qos(depth=7)) == (
        f"@ros2_lv/2/8b20917502ee955ac4476e0266340d5c/0/10/MP/%/%/talker/%chatter/{STRING}/"
        f"{STRING_HASH}/::,7:,:,:,,"
    )


def test_namespaces_and_enclaves_are_mangled() -> None:
    node = NodeIdentity(0, "1f", "cam", namespace="/robot1/front", enclave="/secure")
    assert node.node_token() == "@ros2_lv/0/1f/0/0/NN/%secure/%robot1%front/cam"
    token = node.entity_token(3, "MP", "/robot1/front/image", "sensor_msgs/msg/Image")
    assert "/cam/%robot1%front%image/sensor_msgs::msg::dds_::Image_/RIHS01_" in token


@pytest.mark.parametrize(
    ("qos", "chunk"),
    [
        (Qos(), "::,10:,:,:,,"),
        (Qos(depth=42), "::,:,:,:,,"),
        (Qos(reliability=graph.BEST_EFFORT, depth=5), "2::,5:,:,:,,"),
        (Qos(durability=graph.TRANSIENT_LOCAL, history=graph.KEEP_ALL), ":1:2,10:,:,:,,"),
    ],
)
def test_qos_chunk_writes_only_what_differs_from_rmw_zenohs_defaults(qos: Qos, chunk: str) -> None:
    assert qos.keyexpr() == chunk


def test_attachment_layout() -> None:
    gid = bytes(range(16))
    data = graph.attachment(5, 1_700_000_000_123_456_789, gid)
    assert len(data) == 33
    assert data[:8] == (5).to_bytes(8, "little")
    assert data[8:16] == (1_700_000_000_123_456_789).to_bytes(8, "little")
    assert data[16] == 16 and data[17:] == gid
    assert graph.parse_attachment(data) == (5, 1_700_000_000_123_456_789, gid)
    with pytest.raises(ValueError):
        graph.parse_attachment(data[:-1])
    with pytest.raises(ValueError):
        graph.parse_attachment(data[:16] + b"\x0f" + gid)
    with pytest.raises(ValueError):
        graph.attachment(1, 1, b"short")


def test_gids_are_16_bytes_and_differ_between_tokens() -> None:
    a, b = graph.gid_of("@ros2_lv/0/1/0/1/MP/x"), graph.gid_of("@ros2_lv/0/1/0/2/MP/x")
    assert len(a) == len(b) == 16 and a != b


@pytest.mark.parametrize("name", ["chatter", "/", "/a//b", "/a/", "/1abc", "/a-b", "/a b"])
def test_bad_topic_names_are_refused(name: str) -> None:
    with pytest.raises(ValueError, match="fully qualified ROS 2 name"):
        graph.topic_key(0, name, "std_msgs/msg/String")


@pytest.mark.parametrize(
    ("fields", "match"),
    [
        ({"domain_id": 233}, "domain id"),
        ({"domain_id": -1}, "domain id"),
        ({"name": "my-node"}, "node name"),
        ({"zid": "XYZ"}, "zid"),
        ({"namespace": "robot"}, "namespace"),
    ],
)
def test_bad_identities_are_refused(fields: dict[str, object], match: str) -> None:
    base: dict[str, object] = {"domain_id": 0, "zid": "ab", "name": "n"}
    with pytest.raises(ValueError, match=match):
        NodeIdentity(**{**base, **fields})  # type: ignore[arg-type]


def test_an_entity_id_must_not_be_the_nodes() -> None:
    with pytest.raises(ValueError, match="entity id"):
        NodeIdentity(0, "ab", "n").entity_token(0, "MP", "/t", "std_msgs/msg/String")
