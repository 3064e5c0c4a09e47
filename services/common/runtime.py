"""What every service process does the same way: flags, logging, stop signals, atomic files."""

from __future__ import annotations

import argparse
import logging
import signal
import sys
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any, Protocol, TypeVar

from services.common.config_file import (
    ConfigError,
    check_document,
    checkpoint_every,
    load_document,
    merge,
)
from services.common.files import atomic_write_json
from services.common.options import ListAction, add_log_level
from services.common.runlock import RunDirInUse, RunLock

if TYPE_CHECKING:
    from protocol.keys import Keys

S = TypeVar("S")


def service_parser(name: str, description: str) -> argparse.ArgumentParser:
    """The flags every service takes (the same as the compose file's commands).

    ``--connect/--listen/--zenoh-config/--mode`` come from :mod:`protocol.session`.
    """
    from protocol.session import add_zenoh_args

    parser = argparse.ArgumentParser(prog=f"trackshift {name}", description=description)
    parser.add_argument("--config", help="experiment file (.toml, or the resolved config.json)")
    parser.add_argument(
        "--run-dir", default=None, help="run directory (logs, checkpoints, results)"
    )
    parser.add_argument("--run-id", default=None, help="run id; overrides the config's")
    add_log_level(parser)
    add_zenoh_args(parser, ListAction)
    return parser


def load_service_document(args: argparse.Namespace) -> dict[str, Any]:
    """The experiment document a service runs with: its --config file, with --run-id applied."""
    doc = load_document(args.config) if args.config else check_document({})
    if args.run_id:
        doc = merge(doc, {"experiment": {"run_id": args.run_id}})
    return doc


def run_id_of(doc: dict[str, Any]) -> str:
    """The run id from the document; services refuse to start without one (keys carry it)."""
    run_id = doc.get("experiment", {}).get("run_id")
    if not isinstance(run_id, str) or not run_id:
        raise ConfigError("[experiment].run_id: a run id is needed (set it or pass --run-id)")
    return run_id


def setup_logging(service: str, level: str = "INFO") -> logging.Logger:
    """One line per record, service name first, to stderr (``up`` sends it to the service's log)."""
    logging.basicConfig(
        level=getattr(logging, str(level).upper(), logging.INFO),
        format=f"%(asctime)s {service} [pid %(process)d] %(levelname)s %(name)s: %(message)s",
    )
    return logging.getLogger(f"trackshift.{service}")


class StopFlag:
    """A stop request: set from a signal handler, read by a service's main loop.

    Setting it is one attribute store, so the handler can run any number of times, nested in
    itself too (a second SIGTERM while the first is handled) without waiting on anything;
    ``threading.Event.set`` takes a lock, and a signal delivered while it is held would wait on
    it forever.
    """

    POLL_S = 0.05
    """How often :meth:`wait` looks at the flag."""

    __slots__ = ("signum",)

    def __init__(self) -> None:
        self.signum = 0
        """The last signal that set the flag (-1 when set by :meth:`set`); 0 while unset."""

    def set(self, signum: int = -1) -> None:
        self.signum = signum or -1

    def is_set(self) -> bool:
        return self.signum != 0

    def wait(self, timeout: float | None = None) -> bool:
        """Sleep until the flag is set or ``timeout`` seconds pass (None: until set); whether
        it is set. Sleeps in short steps: no lock, and a signal ends each sleep early."""
        deadline = None if timeout is None else time.monotonic() + timeout
        while not self.is_set():
            left = self.POLL_S if deadline is None else deadline - time.monotonic()
            if left <= 0:
                return False
            time.sleep(min(self.POLL_S, left))
        return True


def stop_event_on_signals() -> StopFlag:
    """A flag set by SIGINT/SIGTERM, so main loops end and close their Zenoh session (an open
    session with a callback subscriber hangs the process at exit). The handler only records
    the signal; the main loop acts on it."""
    stop = StopFlag()

    def _handler(signum: int, _frame: object) -> None:
        stop.signum = signum  # nothing else: safe however often and however nested

    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, _handler)
    return stop


STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM)


def ignore_stop_signals(_signum: int, _frame: object) -> None:
    """SIGINT/SIGTERM while a supervisor (``up``, ``sweep``) stops its children: ignored. The
    stop is under way and bounded (SIGTERM, then SIGKILL after a grace); a second signal must
    not cut it short and leave children running."""


def interrupt_once(_signum: int, _frame: object) -> None:
    """A supervisor's SIGINT/SIGTERM handler: KeyboardInterrupt the first time, so its main loop
    stops the children in order; every later signal is ignored (`ignore_stop_signals`)."""
    for sig in STOP_SIGNALS:
        signal.signal(sig, ignore_stop_signals)
    raise KeyboardInterrupt


def peak_rss_mib() -> float:
    """This process's peak resident memory in MiB (Linux reports ru_maxrss in KiB)."""
    import resource

    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def write_service_stats(
    run_dir: Path | None,
    name: str,
    rejected: dict[str, int],
    log: logging.Logger,
    **extra: Any,
) -> None:
    """A service's end-of-run figures in ``RUN/stats/<name>.json`` (rejected messages per
    reason, peak memory, ``extra``), and one warning line when anything was rejected."""
    if run_dir is not None:
        stats = {"rejected": rejected, "peak_rss_mib": peak_rss_mib(), **extra}
        atomic_write_json(run_dir / "stats" / f"{name}.json", stats)
    total = sum(rejected.values())
    if total:
        log.warning("rejected %d messages: %s", total, rejected)


class Node(Protocol):
    """A service's node: runs until the run is done or ``stop`` is set; returns the exit code."""

    def run(self, stop: StopFlag) -> int: ...


def run_service(
    name: str,
    description: str,
    argv: Sequence[str] | None,
    resolve: Callable[[dict[str, Any]], S],
    make_node: Callable[[Any, Keys, S, Path | None, logging.Logger, int], Node],
    add_args: Callable[[argparse.ArgumentParser], None] | None = None,
    apply_args: Callable[[S, argparse.Namespace], S] | None = None,
) -> int:
    """The life of a service process, the same for all three.

    Flags, logging, the experiment document resolved (a bad file, option or endpoint exits 2
    before any Zenoh session opens), SIGINT/SIGTERM turned into a clean stop, one Zenoh session
    in a ``with`` block (an unclosed one hangs the process at exit), and the node run in it; a
    state file the node refuses to resume from exits 2 too.

    :param name: the service's name (``simulator``, ``learner``, ``evaluator``).
    :param description: the ``--help`` text.
    :param argv: the arguments (None: ``sys.argv``).
    :param resolve: the service's settings from the document.
    :param make_node: builds the node from (session, keys, settings, run_dir, log, checkpoint
        period).
    :param add_args: adds the service's own flags to the shared ones (None: none).
    :param apply_args: the settings with those flags applied, e.g.
        ``dataclasses.replace(settings, shard=args.shard)``; a `ConfigError` it raises exits 2
        like a bad file (None: the settings as resolved).
    """
    from protocol.keys import Keys, simulator_service
    from protocol.session import EndpointInUseError, check_listen_free, open_session, zenoh_config

    parser = service_parser(name, description)
    if add_args is not None:
        add_args(parser)
    args = parser.parse_args(None if argv is None else list(argv))
    log = setup_logging(name, args.log_level)
    try:
        doc = load_service_document(args)
        keys = Keys(run_id_of(doc))
        settings = resolve(doc)
        if apply_args is not None:
            settings = apply_args(settings, args)
        every = checkpoint_every(doc)
        config = zenoh_config(
            mode=args.mode, connect=args.connect, listen=args.listen, config_file=args.zenoh_config
        )
        check_listen_free(args.listen)
    except (ConfigError, ValueError) as exc:
        print(f"trackshift {name}: {exc}", file=sys.stderr)
        return 2
    run_dir = Path(args.run_dir) if args.run_dir else None
    if run_dir is not None and (run_dir / "results.json").exists():
        # A restart after the run ended (or a second launch): nothing is left to do, and
        # waiting for peers that have exited would hang.
        log.info("the run in %s is complete (results.json exists): nothing to do", run_dir)
        return 0
    from services.common.statefile import StateFileError

    lock = None
    if run_dir is not None:
        # One process per service (simulator shard) and run directory: a second one would
        # resume from the same checkpoints as the first and write over its files.
        shard = getattr(args, "shard", 0) or 0
        lock = RunLock(run_dir, simulator_service(shard) if name == "simulator" else name)
        try:
            lock.acquire()
        except RunDirInUse as exc:
            print(f"trackshift {name}: {exc}", file=sys.stderr)
            return 2
        except OSError as exc:
            print(f"trackshift {name}: --run-dir: cannot lock {lock.path}: {exc}", file=sys.stderr)
            return 2
    stop = stop_event_on_signals()
    try:
        with open_session(config) as session:
            return make_node(session, keys, settings, run_dir, log, every).run(stop)
    except (StateFileError, EndpointInUseError) as exc:
        # A state file that cannot be resumed from, or a listen port taken since it was
        # checked, fails the same way at every restart: one line and the exit code `up` does
        # not retry.
        print(f"trackshift {name}: {exc}", file=sys.stderr, flush=True)
        return 2
    finally:
        if lock is not None:
            lock.release()
