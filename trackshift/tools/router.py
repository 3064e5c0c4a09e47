"""`trackshift router`: a Zenoh router for deployments that span several hosts or containers.

The Python zenoh library runs as a router when its config says ``mode: "router"``; this module
has ``protocol.session.zenoh_config`` build that config, as for the services (multicast scouting
off unless the file turns it on), with a router's two differences: it listens on loopback when
told nowhere, and a file of another mode is refused. It opens the session, logs where it listens
and holds it open until SIGINT or SIGTERM, then closes it.
"""

from __future__ import annotations

import argparse
import json
import logging
import signal
import sys
import threading
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from types import FrameType

import zenoh

from protocol.session import check_listen_free, zenoh_config
from services.common.options import add_list, add_log_level
from services.common.runtime import StopFlag, setup_logging

log = logging.getLogger("trackshift.router")

DEFAULT_LISTEN: tuple[str, ...] = ("tcp/127.0.0.1:7447",)
"""Where the router listens when neither ``--listen`` nor the config file says: loopback only."""


class RouterConfigError(ValueError):
    """The router's settings or config file are unusable; the message names the culprit."""


@dataclass(frozen=True)
class RouterSettings:
    """What `trackshift router` is asked to do."""

    listen: tuple[str, ...] = field(default_factory=tuple)
    """Endpoints to listen on (e.g. ``tcp/127.0.0.1:7447``); they replace the config file's.
    Empty: the config file's endpoints, or ``DEFAULT_LISTEN`` when the file has none."""

    config_file: Path | None = None
    """A Zenoh JSON5 config file (e.g. ``trackshift/zenoh/router-secure.json5``) to start from."""


def router_config(settings: RouterSettings) -> zenoh.Config:
    """Build the router's Zenoh config.

    :param settings: listen endpoints and the optional config file to start from.
    :returns: a config in router mode; multicast scouting off unless the file turns it on
        explicitly; listening on ``settings.listen``, else the file's endpoints, else loopback.
    :raises RouterConfigError: the file is missing or malformed, names another mode, or an
        endpoint is malformed.
    """
    try:
        return zenoh_config(
            mode="router",
            listen=settings.listen,
            config_file=settings.config_file,
            default_listen=DEFAULT_LISTEN,
            file_mode_must_match=True,
        )
    except ValueError as exc:
        raise RouterConfigError(str(exc)) from None


def listen_endpoints(config: zenoh.Config) -> list[str]:
    """The endpoints a config listens on, flattened if given per mode.

    :param config: a Zenoh config.
    """
    value = json.loads(config.get_json("listen/endpoints"))
    if isinstance(value, dict):
        value = value.get("router", [])
    return [str(v) for v in value or []]


def serve(
    settings: RouterSettings,
    stop: threading.Event | StopFlag,
    on_ready: Callable[[zenoh.Session], None] | None = None,
) -> None:
    """Run a router until ``stop`` is set, then close it.

    :param settings: what to listen on and which config file to start from.
    :param stop: set it (a signal handler: a `StopFlag`; another thread: either) to shut the
        router down.
    :param on_ready: called with the open session once the router listens.
    :raises RouterConfigError: the settings are unusable.
    :raises zenoh.ZError: Zenoh could not open the router (e.g. the port is taken).
    """
    config = router_config(settings)
    endpoints = listen_endpoints(config)
    with zenoh.open(config) as session:
        log.info("router %s listening on %s", session.zid(), ", ".join(endpoints))
        if on_ready is not None:
            on_ready(session)
        stop.wait()
        log.info("router %s closing", session.zid())


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="trackshift router",
        description="Run a Zenoh router that services on other hosts or containers connect to.",
    )
    add_list(
        parser,
        "--listen",
        metavar="EP",
        help=f"endpoints to listen on (default {DEFAULT_LISTEN[0]})",
    )
    parser.add_argument(
        "--zenoh-config",
        type=Path,
        default=None,
        metavar="FILE",
        help="Zenoh JSON5 config to start from, e.g. trackshift/zenoh/router-secure.json5",
    )
    add_log_level(parser)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of `trackshift router`.

    :param argv: the arguments after ``router``.
    :returns: 0 after a clean shutdown on SIGINT/SIGTERM, 2 on unusable settings or a listen
        address another process holds, 1 when Zenoh cannot open the router otherwise.
    """
    args = _parser().parse_args(list(sys.argv[1:] if argv is None else argv))
    setup_logging("router", args.log_level)
    settings = RouterSettings(listen=tuple(args.listen), config_file=args.zenoh_config)
    stop = StopFlag()

    def _on_signal(signum: int, _frame: FrameType | None) -> None:
        stop.signum = signum  # only recorded: safe when signals come in a burst (StopFlag)

    previous = {sig: signal.signal(sig, _on_signal) for sig in (signal.SIGINT, signal.SIGTERM)}
    try:
        # A taken port is reported at once, by name, like any bad option.
        check_listen_free(listen_endpoints(router_config(settings)), "--listen")
        serve(
            settings,
            stop,
            on_ready=lambda _s: print("router ready", flush=True),
        )
    except ValueError as exc:  # RouterConfigError, EndpointInUseError, a malformed endpoint
        print(f"trackshift router: {exc}", file=sys.stderr)
        return 2
    except zenoh.ZError as exc:
        print(f"trackshift router: Zenoh could not open the router: {exc}", file=sys.stderr)
        return 1
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)
    if stop.signum > 0:
        log.info("stopped by %s", signal.Signals(stop.signum).name)
    return 0


if __name__ == "__main__":
    sys.exit(main())
