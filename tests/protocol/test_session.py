"""Zenoh config helpers: loopback only, explicit endpoints, flags over file; session retries."""

from __future__ import annotations

import argparse
import json
import logging
import socket
from pathlib import Path

import pytest
import zenoh

from protocol.session import (
    PUT_OPTIONS,
    SessionOpenError,
    add_zenoh_args,
    config_from_args,
    free_tcp_endpoint,
    open_session,
    zenoh_config,
)


def get(config: zenoh.Config, key: str) -> object:
    return json.loads(config.get_json(key))


def test_default_listens_nowhere_and_scouts_no_multicast() -> None:
    c = zenoh_config()
    assert get(c, "mode") == "peer"
    assert get(c, "listen/endpoints") == []  # zenoh's own default would be tcp/[::]:0
    assert get(c, "connect/endpoints") == []
    assert get(c, "scouting/multicast/enabled") is False
    assert get(c, "scouting/gossip/enabled") is True


def test_router_default_listens_nowhere_either() -> None:
    assert get(zenoh_config(mode="router"), "listen/endpoints") == []


def test_endpoints_and_mode() -> None:
    c = zenoh_config(mode="client", connect=["tcp/127.0.0.1:7447", "tcp/127.0.0.1:7448"])
    assert get(c, "mode") == "client"
    assert get(c, "connect/endpoints") == ["tcp/127.0.0.1:7447", "tcp/127.0.0.1:7448"]
    c = zenoh_config(listen=["tcp/127.0.0.1:7447"])
    assert get(c, "listen/endpoints") == ["tcp/127.0.0.1:7447"]


@pytest.mark.parametrize("bad", ["127.0.0.1:7447", "tcp", "", "tcp/ x"])
def test_bad_endpoint_names_the_flag(bad: str) -> None:
    with pytest.raises(ValueError, match="--connect"):
        zenoh_config(connect=[bad])
    with pytest.raises(ValueError, match="--listen"):
        zenoh_config(listen=[bad])


def test_bad_mode() -> None:
    with pytest.raises(ValueError, match="--mode"):
        zenoh_config(mode="server")


def test_config_file_then_flags_override(tmp_path: Path) -> None:
    path = tmp_path / "z.json5"
    path.write_text(
        "{ // a json5 file\n mode: 'client', connect: { endpoints: ['tcp/127.0.0.1:1'] },\n"
        " listen: { endpoints: ['tcp/127.0.0.1:2'] } }\n"
    )
    c = zenoh_config(mode=None, config_file=path)
    assert get(c, "mode") == "client"
    assert get(c, "connect/endpoints") == ["tcp/127.0.0.1:1"]
    assert get(c, "listen/endpoints") == ["tcp/127.0.0.1:2"]
    assert get(c, "scouting/multicast/enabled") is False  # the file did not enable it
    c = zenoh_config(
        mode="peer", connect=["tcp/127.0.0.1:3"], listen=["tcp/127.0.0.1:4"], config_file=path
    )
    assert get(c, "mode") == "peer"
    assert get(c, "connect/endpoints") == ["tcp/127.0.0.1:3"]
    assert get(c, "listen/endpoints") == ["tcp/127.0.0.1:4"]


def test_config_file_without_listen_still_listens_nowhere(tmp_path: Path) -> None:
    path = tmp_path / "z.json5"
    path.write_text("{ scouting: { multicast: { enabled: true } } }")
    c = zenoh_config(mode=None, config_file=path)
    assert get(c, "mode") == "peer"
    assert get(c, "listen/endpoints") == []
    assert get(c, "scouting/multicast/enabled") is True  # an explicit file choice is kept


def test_config_file_errors(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="no such file"):
        zenoh_config(config_file=tmp_path / "missing.json5")
    bad = tmp_path / "bad.json5"
    bad.write_text("{ mode: 'server' }")
    with pytest.raises(ValueError, match="--zenoh-config"):
        zenoh_config(config_file=bad)


def test_default_listen_and_a_required_mode(tmp_path: Path) -> None:
    loopback = ["tcp/127.0.0.1:7447"]
    assert get(zenoh_config(mode="router", default_listen=loopback), "listen/endpoints") == loopback
    bare = tmp_path / "bare.json5"
    bare.write_text("{ mode: 'router' }")
    c = zenoh_config(mode="router", config_file=bare, default_listen=loopback)
    assert get(c, "listen/endpoints") == loopback  # the file names none
    own = tmp_path / "own.json5"
    own.write_text("{ mode: 'router', listen: { endpoints: ['tcp/127.0.0.1:2'] } }")
    c = zenoh_config(mode="router", config_file=own, default_listen=loopback)
    assert get(c, "listen/endpoints") == ["tcp/127.0.0.1:2"]  # the file's are kept
    c = zenoh_config(mode="router", listen=["tcp/127.0.0.1:3"], default_listen=loopback)
    assert get(c, "listen/endpoints") == ["tcp/127.0.0.1:3"]
    with pytest.raises(ValueError, match="--listen"):
        zenoh_config(default_listen=["127.0.0.1:7447"])
    peer = tmp_path / "peer.json5"
    peer.write_text("{ mode: 'peer' }")
    assert get(zenoh_config(mode="router", config_file=peer), "mode") == "router"  # overridden
    with pytest.raises(ValueError, match=r"peer\.json5: mode is 'peer'; 'router' is needed"):
        zenoh_config(mode="router", config_file=peer, file_mode_must_match=True)
    silent = tmp_path / "silent.json5"
    silent.write_text("{ }")  # names no mode: the required one is taken
    c = zenoh_config(mode="router", config_file=silent, file_mode_must_match=True)
    assert get(c, "mode") == "router"


def test_add_zenoh_args() -> None:
    parser = argparse.ArgumentParser()
    add_zenoh_args(parser)
    args = parser.parse_args([])
    assert (args.connect, args.listen, args.zenoh_config, args.mode) == ([], [], None, None)
    args = parser.parse_args(
        [
            "--connect",
            "tcp/127.0.0.1:1",
            "--connect",
            "tcp/127.0.0.1:2",
            "--listen",
            "tcp/127.0.0.1:3",
            "--mode",
            "client",
        ]
    )
    assert args.connect == ["tcp/127.0.0.1:1", "tcp/127.0.0.1:2"]
    c = config_from_args(args)
    assert get(c, "mode") == "client"
    assert get(c, "listen/endpoints") == ["tcp/127.0.0.1:3"]
    assert get(config_from_args(parser.parse_args([])), "mode") == "peer"
    with pytest.raises(SystemExit):
        parser.parse_args(["--mode", "server"])


def test_free_tcp_endpoint_is_loopback_and_bindable() -> None:
    endpoint = free_tcp_endpoint()
    assert endpoint.startswith("tcp/127.0.0.1:")
    port = int(endpoint.rsplit(":", 1)[1])
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", port))


def test_put_options_block() -> None:
    assert PUT_OPTIONS["congestion_control"] == zenoh.CongestionControl.BLOCK


@pytest.mark.timeout(30)
def test_client_without_router_fails_clearly_after_retries(
    caplog: pytest.LogCaptureFixture,
) -> None:
    endpoint = free_tcp_endpoint()
    config = zenoh_config(mode="client", connect=[endpoint])
    with (
        caplog.at_level(logging.INFO, logger="trackshift.protocol.session"),
        pytest.raises(SessionOpenError, match=endpoint.split("/")[1]) as err,
    ):
        open_session(config, retries=2, backoff=0.01)
    assert "3 attempts" in str(err.value)
    assert sum("retrying" in r.getMessage() for r in caplog.records) == 2
