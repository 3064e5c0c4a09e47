"""Zenoh session helpers: a loopback-only, explicit-endpoint configuration and safe publishing.

Why this shape:
- Multicast scouting is OFF: two experiments on one machine (or a CI box) must not find each
  other by accident, and multicast is often unavailable in containers. Peers therefore need
  explicit endpoints: one process listens (``--listen tcp/127.0.0.1:7447``), the others connect.
  Gossip scouting stays on so that peers connected to one peer learn about the rest.
- Nothing listens unless asked: zenoh's own default for a peer is ``tcp/[::]:0`` (every
  interface), for a router ``tcp/[::]:7447``; we replace it with no endpoint at all, and never
  bind ``0.0.0.0`` by default. A router or a multi-host deployment passes its endpoints or a
  json5 file (``--zenoh-config``); our flags override the file.
- Frames, commands and events must be put with congestion control BLOCK and reliably: the
  default DROP lost a third of a burst (docs/PROTOCOL.md). Use `publisher` or
  ``session.put(key, payload, **PUT_OPTIONS)``.
- A client fails at once when no router listens, so `open_session` retries with backoff; a
  listen address another process holds is no such case: `check_listen_free` reports it before
  the session opens, and `open_session` gives up on it at once.
"""

from __future__ import annotations

import argparse
import errno
import ipaddress
import json
import logging
import re
import socket
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any, Final

import zenoh

from protocol.codec import encode
from protocol.keys import Keys
from protocol.messages import Message
from protocol.routes import key_of

MODES: Final[tuple[str, ...]] = ("peer", "client", "router")
"""Zenoh session modes."""

HOST_PORT_PROTOCOLS: Final[tuple[str, ...]] = ("tcp", "udp", "tls", "quic", "ws")
"""Locator protocols of the form ``PROTOCOL/HOST:PORT``."""
PATH_PROTOCOLS: Final[tuple[str, ...]] = ("unixsock-stream",)
"""Locator protocols of the form ``PROTOCOL/PATH``."""
_DATAGRAM: Final = frozenset({"udp", "quic"})
# RFC 1123 labels, plus '_' (Docker resolves compose service names such as ``my_router``).
_HOSTNAME_RE: Final = re.compile(
    r"(?=.{1,253}$)[A-Za-z0-9_](?:[A-Za-z0-9_-]{0,61}[A-Za-z0-9_])?"
    r"(?:\.[A-Za-z0-9_](?:[A-Za-z0-9_-]{0,61}[A-Za-z0-9_])?)*\.?"
)
ENDPOINT_FORMS: Final = (
    "expected PROTOCOL/ADDRESS:PORT (PROTOCOL one of tcp, udp, tls, quic, ws; ADDRESS a host "
    "name, an IPv4 address or an [IPv6] one; PORT 1..65535, or 0 to listen on any free one) "
    "or unixsock-stream/PATH, e.g. "
    "tcp/127.0.0.1:7447"
)

PUT_OPTIONS: Final[dict[str, Any]] = {"congestion_control": zenoh.CongestionControl.BLOCK}
"""Keyword arguments for ``session.put`` of frames, commands and events: BLOCK, never DROP.
(``put`` is always reliable on a reliable link; a declared `publisher` also sets it explicitly.)"""

_log = logging.getLogger("trackshift.protocol.session")


class SessionOpenError(RuntimeError):
    """`open_session` gave up: no Zenoh peer or router could be reached."""


class EndpointInUseError(SessionOpenError, ValueError):
    """A listen endpoint's address is taken by another process: retrying cannot help.

    A `ValueError` too, so the commands report it like any other bad option (exit 2)."""


def split_endpoint(value: str, flag: str, *, listen: bool = False) -> tuple[str, str, int | None]:
    """Check a Zenoh endpoint's syntax; return (protocol, host or path, port or None).

    Metadata (``?...``) and a config part (``#...``) after the address are allowed and not
    looked into. Port 0 (any free port) is accepted for a listen endpoint only.

    :param flag: the option for the message (``--listen``, ``--connect``).
    :param listen: the endpoint is listened on (not connected to).
    :raises ValueError: one line naming the flag, the endpoint and the accepted forms.
    """

    def bad(reason: str) -> ValueError:
        return ValueError(f"{flag} {value!r}: {reason}; {ENDPOINT_FORMS}")

    if not isinstance(value, str) or not value:
        raise bad("not a Zenoh endpoint")
    proto, slash, rest = value.partition("/")
    address = re.split(r"[?#]", rest, maxsplit=1)[0]
    if not slash or not address:
        raise bad("not a Zenoh endpoint")
    if proto in PATH_PROTOCOLS:
        if any(c.isspace() for c in address):
            raise bad("a socket path without spaces is needed")
        return proto, address, None
    if proto not in HOST_PORT_PROTOCOLS:
        raise bad(f"unknown protocol {proto!r}")
    host, colon, port_text = address.rpartition(":")
    if not colon or not host:
        raise bad("ADDRESS:PORT needed after the protocol")
    if host.startswith("[") and host.endswith("]"):
        try:
            ipaddress.IPv6Address(host[1:-1].split("%", 1)[0])
        except ValueError:
            raise bad(f"{host} is not an IPv6 address") from None
        host = host[1:-1]
    elif _HOSTNAME_RE.fullmatch(host) is None:
        raise bad(f"{host!r} is not a host name or an IPv4 address (IPv6 goes in brackets)")
    low = 0 if listen else 1
    if not port_text.isdigit() or not low <= int(port_text) <= 65535:
        raise bad(f"port {port_text!r} is not a number in {low}..65535")
    return proto, host, int(port_text)


def check_endpoints(values: Sequence[str], flag: str, *, listen: bool = False) -> list[str]:
    """The endpoints, each checked with `split_endpoint` (a lone string counts as one).

    :raises ValueError: the first malformed one, naming ``flag``.
    """
    if isinstance(values, str):  # a lone string would be iterated per character
        values = [values]
    for value in values:
        split_endpoint(value, flag, listen=listen)
    return list(values)


def check_listen_free(values: Sequence[str], flag: str = "--listen") -> None:
    """Refuse a listen endpoint whose address another process holds, before anything starts.

    Only ``tcp``/``tls``/``ws`` (a stream socket) and ``udp``/``quic`` (a datagram socket)
    endpoints on a concrete port are probed, by binding that address for a moment (with
    SO_REUSEADDR for a stream, as a listener sets it, so a closed connection's TIME_WAIT does
    not count as taken). Anything the probe cannot decide (no such host here, no IPv6) is
    left for Zenoh to report.

    :raises EndpointInUseError: the address is taken, naming the flag and the endpoint.
    :raises ValueError: a malformed endpoint.
    """
    for value in check_endpoints(values, flag, listen=True):
        proto, host, port = split_endpoint(value, flag, listen=True)
        if port is None or port == 0:
            continue
        kind = socket.SOCK_DGRAM if proto in _DATAGRAM else socket.SOCK_STREAM
        try:
            family, _, _, _, addr = socket.getaddrinfo(host, port, type=kind)[0]
            sock = socket.socket(family, kind)
        except OSError:
            continue
        with sock:
            if kind == socket.SOCK_STREAM:
                sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            try:
                sock.bind(addr)
            except OSError as exc:
                if exc.errno == errno.EADDRINUSE:
                    raise EndpointInUseError(_in_use(flag, value)) from None


def _in_use(flag: str, endpoint: str) -> str:
    return (
        f"{flag} {endpoint}: address already in use (another process listens there); "
        "choose another port"
    )


def _is_zenoh_default_listen(value: Any) -> bool:
    # When no file set listen/endpoints, zenoh reports its per-mode default (a dict).
    return isinstance(value, dict)


def zenoh_config(
    *,
    mode: str | None = "peer",
    connect: Sequence[str] = (),
    listen: Sequence[str] = (),
    config_file: str | Path | None = None,
    default_listen: Sequence[str] = (),
    file_mode_must_match: bool = False,
) -> zenoh.Config:
    """Build a Zenoh config: explicit endpoints only, multicast scouting off, gossip on.

    :param mode: ``"peer"``, ``"client"`` or ``"router"``; None keeps the file's mode (peer if
        the file sets none).
    :param connect: endpoints to connect to, e.g. ``["tcp/127.0.0.1:7447"]``; replaces the
        file's list when given.
    :param listen: endpoints to listen on; replaces the file's list when given.
    :param config_file: a zenoh json5 config loaded first (`zenoh.Config.from_file`); our
        arguments override it. Multicast scouting is turned off unless the file enables it.
    :param default_listen: endpoints listened on when neither ``listen`` nor the file names any
        (a service then listens nowhere; ``trackshift router`` on loopback).
    :param file_mode_must_match: refuse a file that names a mode other than ``mode`` instead of
        overriding it (a router started from a peer's file is a mistake, not a choice).
    :raises ValueError: for an unknown mode, a malformed endpoint, an unreadable config file or
        one of another mode than required.
    """
    if mode is not None and mode not in MODES:
        raise ValueError(f"--mode: {mode!r} is not one of {', '.join(MODES)}")
    connect = check_endpoints(connect, "--connect")
    listen = check_endpoints(listen, "--listen", listen=True)
    default_listen = check_endpoints(default_listen, "--listen", listen=True)
    if config_file is not None:
        path = Path(config_file)
        if not path.is_file():
            raise ValueError(f"--zenoh-config: no such file {str(path)!r}")
        try:
            config = zenoh.Config.from_file(path)
        except zenoh.ZError as exc:
            raise ValueError(f"--zenoh-config: cannot load {str(path)!r}: {exc}") from None
        file_mode = json.loads(config.get_json("mode"))
        if file_mode_must_match and file_mode not in (None, mode):
            raise ValueError(
                f"--zenoh-config {path}: mode is {file_mode!r}; {mode!r} is needed here"
            )
    else:
        config = zenoh.Config()

    def put(key: str, value: Any) -> None:
        try:
            config.insert_json5(key, json.dumps(value))
        except zenoh.ZError as exc:
            raise ValueError(f"zenoh config {key} = {value!r} refused: {exc}") from None

    if mode is not None:
        put("mode", mode)
    elif json.loads(config.get_json("mode")) is None:
        put("mode", "peer")
    if connect or config_file is None:
        put("connect/endpoints", connect)
    if listen:
        put("listen/endpoints", listen)
    elif _is_zenoh_default_listen(json.loads(config.get_json("listen/endpoints"))):
        put("listen/endpoints", default_listen)
    if config_file is None or json.loads(config.get_json("scouting/multicast/enabled")) is None:
        put("scouting/multicast/enabled", False)
    if config_file is None or json.loads(config.get_json("scouting/gossip/enabled")) is None:
        put("scouting/gossip/enabled", True)
    return config


def add_zenoh_args(
    parser: argparse.ArgumentParser,
    list_action: str | type[argparse.Action] = "append",
    **list_kwargs: Any,
) -> None:
    """Add ``--connect``, ``--listen`` (both lists), ``--zenoh-config`` and ``--mode``.

    Turn the parsed namespace into a config with `config_from_args`.

    :param parser: the service's argument parser.
    :param list_action: the argparse action of the two lists (default: repeatable); the
        ``trackshift`` commands pass theirs, which also splits commas.
    :param list_kwargs: more keywords for that action.
    """
    how = "repeatable" if list_action == "append" else "comma-separated; repeatable"
    group = parser.add_argument_group("zenoh")
    group.add_argument(
        "--connect",
        action=list_action,
        default=[],
        metavar="ENDPOINT",
        help=f"Zenoh endpoints to connect to, e.g. tcp/127.0.0.1:7447 ({how})",
        **list_kwargs,
    )
    group.add_argument(
        "--listen",
        action=list_action,
        default=[],
        metavar="ENDPOINT",
        help=f"Zenoh endpoints to listen on, e.g. tcp/127.0.0.1:7447 ({how}; default: none)",
        **list_kwargs,
    )
    group.add_argument(
        "--zenoh-config",
        default=None,
        metavar="FILE",
        help="Zenoh json5 config file; --mode/--connect/--listen override it",
    )
    group.add_argument(
        "--mode",
        choices=MODES,
        default=None,
        help="Zenoh session mode (default: the file's, else peer)",
    )


def config_from_args(args: argparse.Namespace) -> zenoh.Config:
    """The `zenoh_config` for a namespace parsed with `add_zenoh_args`.

    :param args: the parsed arguments.
    """
    return zenoh_config(
        mode=args.mode,
        connect=args.connect,
        listen=args.listen,
        config_file=args.zenoh_config,
    )


def free_tcp_endpoint(host: str = "127.0.0.1") -> str:
    """``tcp/127.0.0.1:<port>`` with a port free right now (tests, ``trackshift up``).

    The port is released before returning, so another process could take it in between; that
    race is accepted for tests and local runs.

    :param host: loopback address to probe.
    """
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as sock:
        sock.bind((host, 0))
        port = sock.getsockname()[1]
    return f"tcp/{host}:{port}"


def publisher(session: zenoh.Session, key: str, *, express: bool = False) -> zenoh.Publisher:
    """Declare a publisher with congestion control BLOCK and reliable delivery.

    Use it for frames, commands and events (never DROP: it lost a third of a burst).

    :param session: an open session.
    :param key: a concrete key from `protocol.keys.Keys`.
    :param express: send at once without batching (lower latency, more packets).
    """
    return session.declare_publisher(
        key,
        congestion_control=zenoh.CongestionControl.BLOCK,
        reliability=zenoh.Reliability.RELIABLE,
        express=express,
    )


def has_subscribers(pub: zenoh.Publisher) -> bool:
    """Whether any subscriber matching the publisher's key is known to its session.

    Beware: zenoh 1.10's stub types ``Publisher.matching_status`` as ``bool`` but it returns a
    ``MatchingStatus`` object, which is always truthy; its ``.matching`` is the answer.

    :param pub: a declared publisher.
    """
    status: Any = pub.matching_status
    return bool(getattr(status, "matching", status))


def wait_for_subscribers(pub: zenoh.Publisher, timeout: float) -> bool:
    """Wait until `has_subscribers` (a put before that reaches nobody); False on timeout.

    :param pub: a declared publisher.
    :param timeout: seconds to wait at most.
    """
    deadline = time.monotonic() + timeout
    while not has_subscribers(pub):
        if time.monotonic() >= deadline:
            return False
        time.sleep(0.005)
    return True


def open_session(config: zenoh.Config, retries: int = 20, backoff: float = 0.1) -> zenoh.Session:
    """Open a session, retrying with exponential backoff (a client fails at once without router).

    Use it as a context manager (``with open_session(cfg) as session:``) so that the session is
    closed on every path: a process hangs at exit if it is not.

    :param config: from `zenoh_config`.
    :param retries: attempts after the first before giving up.
    :param backoff: first wait in seconds; doubled each attempt, capped at 2 s.
    :raises EndpointInUseError: at once, when a listen endpoint's address is taken.
    :raises SessionOpenError: when every attempt failed, naming mode and endpoints.
    """
    delay = backoff
    for attempt in range(retries + 1):
        try:
            return zenoh.open(config)
        except zenoh.ZError as exc:
            if "Address already in use" in str(exc):
                # A listener cannot bind: unlike a router not up yet, waiting will not mend it.
                listen = json.loads(config.get_json("listen/endpoints"))
                taken = [e for e in listen if isinstance(listen, list) and e in str(exc)]
                raise EndpointInUseError(
                    _in_use("listen", taken[0]) if taken else f"listen {listen}: {exc}"
                ) from None
            if attempt == retries:
                mode = config.get_json("mode")
                connect = config.get_json("connect/endpoints")
                raise SessionOpenError(
                    f"could not open a Zenoh session (mode {mode}, connect {connect}) after "
                    f"{retries + 1} attempts: {exc}. Is the router/peer running and listening "
                    "there? (multicast scouting is off: endpoints must be given explicitly)"
                ) from None
            _log.info(
                "zenoh open failed (attempt %d): %s; retrying in %.2fs", attempt + 1, exc, delay
            )
            time.sleep(delay)
            delay = min(2.0, delay * 2)
    raise AssertionError("unreachable")


class Publishers:
    """Puts messages on their keys (`protocol.routes.key_of`) through one reliable publisher per
    key, declared on first use: how a node sends what its core emits.

    :param session: an open session (closed by the caller, which undeclares nothing: the
        publishers go with the session).
    :param keys: the run's keys.
    """

    def __init__(self, session: zenoh.Session, keys: Keys) -> None:
        self.session = session
        self.keys = keys
        self.pubs: dict[str, zenoh.Publisher] = {}

    def put(self, msg: Message) -> None:
        """Encode ``msg`` and put it on its key."""
        key = key_of(self.keys, msg)
        pub = self.pubs.get(key)
        if pub is None:
            pub = self.pubs[key] = publisher(self.session, key)
        pub.put(encode(msg))
