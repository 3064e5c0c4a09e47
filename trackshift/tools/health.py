"""``trackshift health ROLE``: whether a service of a run is up, for compose healthchecks.

A service is up while its liveliness token ``trackshift/<run>/alive/<ROLE>`` is declared (each
declares it once its subscribers and queryables are in place). The command joins the Zenoh
network given by ``--connect``/``--zenoh-config``/``--mode`` (the services' flags), asks for
that token until it answers or ``--timeout`` seconds pass, and closes its session. Exit status:
0 when the token is there, 1 when it is not (or the network cannot be reached) within the
timeout, 2 for bad options (no run id, a malformed endpoint or role).
"""

from __future__ import annotations

import argparse
import sys
import time
from collections.abc import Sequence

import zenoh

from protocol.keys import Keys, check_id
from services.common.config_file import ConfigError
from services.common.options import ListAction, add_log_level
from services.common.runtime import load_service_document, run_id_of, setup_logging

DEFAULT_TIMEOUT_S = 5.0
"""How long ``health`` looks for the token by default (compose's healthcheck timeout is more)."""
QUERY_S = 1.0
"""The longest one liveliness query waits; the queries repeat until the timeout."""
MAX_TIMEOUT_S = 3600.0
"""Largest ``--timeout`` (a typo guard)."""


def build_parser() -> argparse.ArgumentParser:
    from protocol.session import add_zenoh_args

    p = argparse.ArgumentParser(
        prog="trackshift health",
        description="Exit 0 when a service's liveliness token is up on the Zenoh network, "
        "1 when it is not within --timeout (a container healthcheck).",
    )
    p.add_argument("role", metavar="ROLE", help="service: simulator, learner, evaluator, ...")
    p.add_argument("--config", help="experiment file whose [experiment].run_id is the run's")
    p.add_argument("--run-id", default=None, help="run id; overrides the config's")
    p.add_argument(
        "--timeout",
        type=float,
        default=DEFAULT_TIMEOUT_S,
        metavar="SECONDS",
        help=f"how long to look for the token (default {DEFAULT_TIMEOUT_S:g})",
    )
    add_log_level(p)
    add_zenoh_args(p, ListAction)
    return p


def token_present(session: zenoh.Session, key: str, timeout_s: float) -> bool:
    """Whether the liveliness token ``key`` answers within ``timeout_s`` seconds; the query is
    repeated, so a token declared meanwhile is seen too."""
    deadline = time.monotonic() + timeout_s
    while True:
        left = deadline - time.monotonic()
        wait = max(0.05, min(QUERY_S, left))
        for reply in session.liveliness().get(key, timeout=wait):
            if reply.ok is not None:
                return True
        if deadline - time.monotonic() <= 0:
            return False
        time.sleep(min(0.1, max(0.0, deadline - time.monotonic())))


def main(argv: Sequence[str] | None = None) -> int:
    from protocol.session import SessionOpenError, open_session, zenoh_config

    args = build_parser().parse_args(None if argv is None else list(argv))
    log = setup_logging("health", args.log_level)
    try:
        role = check_id(args.role, "role")
        if not 0 < args.timeout <= MAX_TIMEOUT_S:
            raise ConfigError(f"--timeout: seconds in (0, {MAX_TIMEOUT_S:g}], got {args.timeout:g}")
        keys = Keys(run_id_of(load_service_document(args)))
        config = zenoh_config(
            mode=args.mode, connect=args.connect, listen=args.listen, config_file=args.zenoh_config
        )
    except ValueError as exc:  # ConfigError is one
        print(f"trackshift health: {exc}", file=sys.stderr)
        return 2
    key = keys.alive(role)
    started = time.monotonic()
    try:
        with open_session(config, retries=2) as session:
            left = max(0.05, args.timeout - (time.monotonic() - started))
            up = token_present(session, key, left)
    except (SessionOpenError, zenoh.ZError) as exc:
        print(f"trackshift health: {role}: no Zenoh session: {exc}", file=sys.stderr)
        return 1
    if up:
        log.debug("%s is up", key)
        print(f"{role}: up")
        return 0
    print(f"trackshift health: {role}: no token {key} within {args.timeout:g} s", file=sys.stderr)
    return 1


if __name__ == "__main__":
    sys.exit(main())
