"""`trackshift router`: its config (router mode, loopback and no multicast by default) and a real
router subprocess that two client sessions talk through."""

from __future__ import annotations

import json
import re
import signal
import threading
from pathlib import Path

import pytest
import zenoh

from tests.deploy.helpers import ZENOH_DIR, free_port, router_process, wait_until
from trackshift.tools.router import (
    DEFAULT_LISTEN,
    RouterConfigError,
    RouterSettings,
    listen_endpoints,
    main,
    router_config,
)


def _get(config: zenoh.Config, key: str) -> object:
    return json.loads(config.get_json(key))


def test_default_config_is_a_loopback_router_without_multicast() -> None:
    config = router_config(RouterSettings())
    assert _get(config, "mode") == "router"
    assert _get(config, "scouting/multicast/enabled") is False
    assert listen_endpoints(config) == list(DEFAULT_LISTEN) == ["tcp/127.0.0.1:7447"]


def test_listen_flags_replace_the_files_endpoints() -> None:
    config = router_config(
        RouterSettings(
            listen=("tcp/127.0.0.1:7500", "tcp/127.0.0.1:7501"),
            config_file=ZENOH_DIR / "router.json5",
        )
    )
    assert listen_endpoints(config) == ["tcp/127.0.0.1:7500", "tcp/127.0.0.1:7501"]


def test_files_endpoints_are_kept_without_flags() -> None:
    config = router_config(RouterSettings(config_file=ZENOH_DIR / "router-secure.json5"))
    assert listen_endpoints(config) == ["tls/127.0.0.1:7447"]
    assert _get(config, "access_control/enabled") is True


def test_a_file_without_endpoints_still_gets_loopback(tmp_path: Path) -> None:
    path = tmp_path / "bare.json5"
    path.write_text("{ scouting: { multicast: { enabled: true } } }")
    config = router_config(RouterSettings(config_file=path))
    assert listen_endpoints(config) == list(DEFAULT_LISTEN)
    # an explicit choice in the file is the operator's
    assert _get(config, "scouting/multicast/enabled") is True


@pytest.mark.parametrize(
    ("settings", "message"),
    [
        (RouterSettings(config_file=ZENOH_DIR / "peer.json5"), "peer.json5: mode is 'peer'"),
        (RouterSettings(config_file=Path("/nonexistent/router.json5")), "no such file"),
        (RouterSettings(listen=("127.0.0.1:7447",)), "expected PROTOCOL/ADDRESS:PORT"),
    ],
)
def test_bad_settings_name_the_culprit(settings: RouterSettings, message: str) -> None:
    with pytest.raises(RouterConfigError, match=re.escape(message)):
        router_config(settings)


def test_malformed_file_is_refused_with_its_name(tmp_path: Path) -> None:
    path = tmp_path / "broken.json5"
    path.write_text("{ mode: ")
    with pytest.raises(RouterConfigError, match=r"broken\.json5"):
        router_config(RouterSettings(config_file=path))
    assert main(["--zenoh-config", str(path)]) == 2


def test_shipped_configs_parse_and_keep_multicast_off() -> None:
    files = sorted(ZENOH_DIR.glob("*.json5"))
    assert {f.name for f in files} >= {
        "peer.json5",
        "client.json5",
        "router.json5",
        "router-secure.json5",
        "simulator-secure.json5",
        "learner-secure.json5",
        "evaluator-secure.json5",
        "compose-router.json5",
        "compose-client.json5",
    }
    for path in files:
        config = zenoh.Config.from_file(str(path))
        assert _get(config, "scouting/multicast/enabled") is False, path.name


def _client(port: int) -> zenoh.Config:
    config = zenoh.Config.from_file(str(ZENOH_DIR / "client.json5"))
    config.insert_json5("connect/endpoints", json.dumps([f"tcp/127.0.0.1:{port}"]))
    return config


@pytest.mark.timeout(60)
def test_two_clients_exchange_a_message_through_trackshift_router() -> None:
    port = free_port()
    with router_process(["--listen", f"tcp/127.0.0.1:{port}"]) as proc:
        got: list[bytes] = []
        with zenoh.open(_client(port)) as a, zenoh.open(_client(port)) as b:
            # both are clients: the only way between them is the router
            assert len(a.info.routers_zid()) == 1 and a.info.peers_zid() == []
            assert a.info.routers_zid() == b.info.routers_zid()
            b.declare_subscriber(
                "trackshift/router-test/ping", lambda s: got.append(s.payload.to_bytes())
            )

            def sent_and_seen() -> bool:
                if not got:
                    a.put("trackshift/router-test/ping", b"hello")
                return bool(got)

            assert wait_until(sent_and_seen, timeout=10.0, step=0.1)
            assert set(got) == {b"hello"}
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(timeout=10) == 0
        assert proc.stderr is not None
        log = proc.stderr.read()
        assert f"listening on tcp/127.0.0.1:{port}" in log and "closing" in log


@pytest.mark.timeout(60)
def test_router_refuses_a_taken_port(capsys: pytest.CaptureFixture[str]) -> None:
    port = free_port()
    with router_process(["--listen", f"tcp/127.0.0.1:{port}"]):
        assert main(["--listen", f"tcp/127.0.0.1:{port}"]) == 2
    err = capsys.readouterr().err
    assert f"--listen tcp/127.0.0.1:{port}: address already in use" in err


@pytest.mark.timeout(60)
def test_serve_in_process_stops_on_the_event() -> None:
    from trackshift.tools.router import serve

    port = free_port()
    stop, ready = threading.Event(), threading.Event()
    thread = threading.Thread(
        target=serve,
        args=(RouterSettings(listen=(f"tcp/127.0.0.1:{port}",)), stop, lambda _s: ready.set()),
    )
    thread.start()
    try:
        assert ready.wait(20)
        with zenoh.open(_client(port)) as client:
            assert len(client.info.routers_zid()) == 1
    finally:
        stop.set()
        thread.join(20)
    assert not thread.is_alive()
