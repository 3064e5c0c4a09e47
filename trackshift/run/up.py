"""``trackshift up``: the whole experiment on this machine, like ``docker compose up``.

Starts the simulator, the learner and the evaluator as separate OS processes on loopback (each
the same command a user runs by hand), watches their progress over Zenoh, prints the paper-style
table at the end and stops everything cleanly, on Ctrl-C too. Exit status: 0 when the run
completed; 1 when a service failed (crashed or exited before the run ended, beyond
``--restarts``) or the run stalled (no progress for ``--stall-timeout`` seconds); 2 for a bad
config or option, or a run directory in use by another ``up`` or service (nothing started);
130 on Ctrl-C or SIGTERM.

Supervision, like compose's ``restart: on-failure``: a service that crashes, or exits 0 while
the run has not ended (no ``results.json``, e.g. after a stray SIGTERM), is restarted from its
checkpoint up to ``--restarts`` times. A watchdog stops a run that makes no progress (no
training step in the learner's stats, no sub-task event, evaluation step or result, no file
written under ``state/``, ``traces/``, ``checkpoints/``, ``snapshots/``) for
``--stall-timeout`` seconds (``[experiment].stall_timeout``, default 300; 0 disables it),
saying which part stalled at which step. `up` holds ``RUN/.up.lock`` (``fcntl.flock``) for its
whole life and each service its own ``RUN/.<service>.lock``, so a second ``up`` or a service
started by hand on the same directory is refused at once.

A run directory is resumable (lockstep): ``up`` again on a partial run (a ``config.json`` and no
``results.json``, e.g. after Ctrl-C, SIGTERM or a reboot) with the same experiment reuses that
``config.json``, and so its run id, and the services resume from their checkpoints; the results
equal an uninterrupted run's. Same experiment means the same resolved document except the run
id (preset, seed, schedule, steps, world, learner and evaluator settings): a different one is
refused (exit 2) naming the differences, never mixed into the same directory. ``--fresh``
clears the directory first (a directory holding files a run does not write is never cleared).
A realtime run cannot resume: it is refused unless ``--fresh``.

With ``[experiment].sim_processes`` = P > 1 the simulator runs as P processes, ``simulator``
(shard 0) and ``simulator-1`` .. ``simulator-{P-1}`` (``--shard k``), each with its own log. A
run with ``train_envs`` > 1 keeps no checkpoints of its training envs: a crashed service is
not restarted (the run fails), and a partial run directory of it is refused unless ``--fresh``.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import signal
import sys
import time
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from protocol.keys import simulator_service
from services.common.config_file import (
    MAX_SEED,
    MAX_STEPS,
    STALL_TIMEOUT,
    ConfigError,
    check_document,
    integer,
    load_document,
    merge,
    section,
    set_overrides,
    stall_timeout,
)
from services.common.files import atomic_write_json
from services.common.options import add_list, add_log_level, add_out, add_set
from services.common.runlock import RunDirInUse, RunLock
from services.common.runtime import (
    STOP_SIGNALS,
    ignore_stop_signals,
    interrupt_once,
    setup_logging,
)
from services.common.statefile import StateFileError
from services.learner.agents import deep_algorithms
from trackshift.experiment import Experiment, resolve_experiment
from trackshift.run.live import add_viewer_options, viewer_args, with_viewer
from trackshift.run.monitor import Monitor, Progress
from trackshift.run.progress import ProgressView, totals_of
from trackshift.run.rundir import (
    CONFIG,
    RESULTS,
    check_clearable,
    clear_run_dir,
    in_use,
    log_path,
    resume_experiment,
    resume_note,
    stats_path,
)
from trackshift.run.supervisor import Child, describe_exit
from trackshift.run.watchdog import DISK_POLL_S, Watchdog, disk_signature, stall_message

SERVICES = ("simulator", "learner", "evaluator")
"""The services of a one-simulator run, in start order (see :func:`service_names`)."""
FATAL_EXITS = (2, 3)
"""Exit codes that a restart cannot mend: 2 a config error, 3 a diverged network."""


def service_names(sim_processes: int = 1) -> tuple[str, ...]:
    """The processes `up` starts, in order: ``simulator`` (shard 0), ``simulator-1`` ..
    ``simulator-{P-1}``, then the learner and the evaluator."""
    shards = tuple(simulator_service(k) for k in range(1, sim_processes))
    return (SERVICES[0], *shards, *SERVICES[1:])


def shard_of(name: str) -> int | None:
    """The shard a simulator process name stands for (``simulator`` 0, ``simulator-k`` k);
    None for another service."""
    if name == "simulator":
        return 0
    head, _, tail = name.partition("-")
    return int(tail) if head == "simulator" and tail.isdigit() else None


TRANSPORTS = ("zenoh", "inproc")
"""How ``up`` wires the services: separate processes over Zenoh, or cores in one process."""
NO_RESTART = "a run with train_envs > 1 cannot restart a service (no checkpoints)"
MAX_RESTARTS = 1000
"""Largest ``--restarts`` (a typo guard)."""


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="trackshift up",
        description="Run a whole experiment locally: simulator, learner and evaluator as "
        "separate processes on loopback.",
    )
    p.add_argument("--config", help="experiment file (TOML); options below override it")
    p.add_argument("--preset", help="learner preset (qtable, qtable-speedy, dqn-er, ...)")
    deep = deep_algorithms()
    p.add_argument("--algorithm", choices=deep, help="switch a deep preset's algorithm")
    p.add_argument(
        "--schedule", help="named schedule (paper, appearance, crossed, revisit, or [schedules])"
    )
    p.add_argument("--world", help="named world: default or ideal")
    p.add_argument("--train-steps", type=int, help="training steps of every sub-task")
    p.add_argument("--eval-steps", type=int, help="evaluation steps per frozen policy")
    p.add_argument("--seed", type=int, help="experiment seed")
    p.add_argument("--run-id", help="run id (default: <preset>-s<seed>-<random>)")
    add_out(p, help="run directory (default: runs/<run id>)", deprecated=["--run-dir"])
    p.add_argument("--realtime", action="store_true", default=None, help="tick at 5 Hz")
    add_set(p)
    add_list(
        p,
        "--listen",
        metavar="ENDPOINT",
        help="extra Zenoh endpoints the simulator listens on, so an outside program can attach "
        "(e.g. tcp/127.0.0.1:7447); only the simulator's: the learner and evaluator stay on "
        "up's own loopback ports",
    )
    p.add_argument(
        "--restarts",
        type=int,
        default=5,
        help="times a crashed service, or one that exits before the run ended, is restarted "
        "(from its checkpoint) before the run is given up (default 5; 0 = never)",
    )
    p.add_argument(
        "--stall-timeout",
        type=float,
        default=None,
        metavar="SECONDS",
        help="stop the run (exit 1) when it makes no progress for this long: no training step, "
        "evaluation step or checkpoint (default [experiment].stall_timeout, else "
        f"{STALL_TIMEOUT:g}; 0 = never)",
    )
    p.add_argument(
        "--fresh",
        action="store_true",
        help="clear the run directory first and start over (default: a partial run of the same "
        "experiment there is resumed from its checkpoints; another experiment's is refused)",
    )
    p.add_argument(
        "--transport",
        choices=TRANSPORTS,
        default="zenoh",
        help="zenoh (default): three processes over Zenoh on loopback; inproc: the three "
        "services' cores in this process, wired by direct calls (lockstep only; the same "
        "results, faster, no distribution)",
    )
    p.add_argument("--quiet", action="store_true", help="no progress lines")
    add_viewer_options(p)
    add_log_level(p)
    return p


def experiment_document(args: argparse.Namespace) -> dict[str, Any]:
    """The experiment document from ``--config`` and the command-line overrides."""
    doc = load_document(args.config) if args.config else check_document({})
    # --set after the file, the named options after --set: the more specific wins.
    doc = merge(doc, set_overrides(getattr(args, "sets", [])))
    # A flag's value is reported as the flag, not as the [experiment] key it sets.
    for flag, low, high in (("train_steps", 1, MAX_STEPS), ("eval_steps", 1, MAX_STEPS),
                            ("seed", 0, MAX_SEED)):  # fmt: skip
        if getattr(args, flag) is not None:
            integer(getattr(args, flag), "--" + flag.replace("_", "-"), low, high)
    overrides: dict[str, Any] = {}
    for flag, key in (
        ("preset", "preset"),
        ("schedule", "schedule"),
        ("world", "world"),
        ("train_steps", "train_steps"),
        ("eval_steps", "eval_steps"),
        ("seed", "seed"),
        ("run_id", "run_id"),
        ("realtime", "realtime"),
    ):
        value = getattr(args, flag)
        if value is not None:
            overrides[key] = value
    doc = merge(doc, {"experiment": overrides})
    if args.algorithm:
        doc = merge(doc, {"learner": {"algorithm": args.algorithm}})
    return doc


def service_commands(
    config_path: Path,
    run_dir: Path,
    extra_listen: Sequence[str],
    sim_processes: int = 1,
    log_level: str = "INFO",
) -> tuple[dict[str, list[str]], list[str]]:
    """Each service's command line (the same ``trackshift <service>`` a user runs by hand) and
    the endpoints `up`'s own monitor session connects to.

    Peers on fixed loopback ports, each connecting to the ones started before it (multicast
    scouting is off, so nobody is found by chance). Simulator shards k > 0 (``simulator-k``)
    run ``trackshift simulator --shard k``; extra ``--listen`` endpoints go to shard 0.
    """
    from protocol.session import free_tcp_endpoint

    names = service_names(sim_processes)
    endpoints = {name: free_tcp_endpoint() for name in names}
    base = [sys.executable, "-m", "trackshift"]
    cmds: dict[str, list[str]] = {}
    for i, name in enumerate(names):
        shard = shard_of(name)
        command = name if shard is None else "simulator"
        argv = [*base, command, "--config", str(config_path), "--run-dir", str(run_dir)]
        if shard:
            argv += ["--shard", str(shard)]
        if log_level != "INFO":
            argv += ["--log-level", log_level]
        argv += ["--listen", endpoints[name]]
        if shard == 0:
            for ep in extra_listen:
                argv += ["--listen", ep]
        for other in names[:i]:
            argv += ["--connect", endpoints[other]]
        cmds[name] = argv
    return cmds, [endpoints[n] for n in names]


def check_counts(args: argparse.Namespace) -> None:
    """Refuse counts that make no sense before anything starts.

    :raises ConfigError: a negative ``--restarts`` or ``--stall-timeout``.
    """
    if getattr(args, "transport", "zenoh") == "inproc" and args.listen:
        raise ConfigError("--listen: an in-process run has no Zenoh session to listen on")
    if not 0 <= args.restarts <= MAX_RESTARTS:
        raise ConfigError(
            f"--restarts: a count in 0..{MAX_RESTARTS} (0 = never restart), got {args.restarts}"
        )
    if args.stall_timeout is not None and not 0 <= args.stall_timeout < float("inf"):
        raise ConfigError(
            f"--stall-timeout: seconds >= 0 (0 disables the watchdog), got {args.stall_timeout:g}"
        )


@dataclass
class Plan:
    """What `main` settled before starting anything."""

    exp: Experiment
    run_dir: Path
    stall_s: float
    lock: RunLock


def prepare(args: argparse.Namespace) -> Plan | int:
    """Resolve the experiment, lock the run directory, clear or resume it; an exit code when
    nothing is to run (2 for a bad config or option or a run directory in use, 0 for a
    complete run), with its message printed."""
    lock: RunLock | None = None
    resumed = False
    try:
        check_counts(args)
        _check_listen(args.listen)
        doc = experiment_document(args)
        exp = resolve_experiment(doc)
        if args.transport == "inproc" and exp.sim.realtime:
            raise ConfigError("--transport inproc runs lockstep only (realtime = false)")
        stall_s = (
            float(args.stall_timeout) if args.stall_timeout is not None else stall_timeout(doc)
        )
        run_dir = Path(args.out or Path("runs") / exp.run_id).resolve()
        results_path = run_dir / RESULTS
        if args.fresh:
            check_clearable(run_dir)  # a foreign directory is refused before we write to it
        elif run_dir.exists() and not run_dir.is_dir():
            raise ConfigError(f"--out: {run_dir} is not a directory")
        elif results_path.exists():
            # Complete: only read (a finished run may well be read-only), so no lock either.
            print(f"trackshift up: the run in {run_dir} is already complete", file=sys.stderr)
            print_results(results_path, path=False)
            return 0
        # Held until `up` ends: a second `up` here would resume the same checkpoints and
        # interleave the action log with ours.
        lock = RunLock(run_dir, "up")
        try:
            lock.acquire()
        except OSError as exc:
            raise ConfigError(f"--out: cannot lock {lock.path}: {exc}") from exc
        # A service started by hand on this directory (any shard count): ours would be
        # refused one by one, and --fresh must not clear files it is writing.
        busy = in_use(run_dir)
        if busy is not None:
            raise busy
        if args.fresh:
            if clear_run_dir(run_dir):
                print(f"trackshift up: --fresh: cleared {run_dir}", file=sys.stderr)
        else:
            given = section(doc, "experiment").get("run_id")
            exp, resumed = resume_experiment(run_dir, exp, given)
        if resumed:
            # Always shown, --quiet or not: the run goes on from its checkpoints.
            print(resume_note(run_dir, exp), file=sys.stderr, flush=True)
    except (ConfigError, RunDirInUse, StateFileError) as exc:
        if lock is not None:
            lock.release()
        print(f"trackshift up: {exc}", file=sys.stderr)
        return 2
    return Plan(exp, run_dir, stall_s, lock)


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(None if argv is None else list(argv))
    setup_logging("up", args.log_level)
    plan = prepare(args)
    if isinstance(plan, int):
        return plan
    try:
        plan.exp = with_viewer(args, plan.exp)
        if args.transport == "inproc":
            return in_process(args, plan.exp, plan.run_dir)
        return supervise(args, plan.exp, plan.run_dir, plan.stall_s)
    finally:
        plan.lock.release()


def in_process(args: argparse.Namespace, exp: Experiment, run_dir: Path) -> int:
    """The run's three cores in this process (``--transport inproc``); the exit code."""
    from services.common.config_file import checkpoint_every
    from trackshift.run.inproc import run_in_process

    write_config(run_dir, exp)
    say = sayer(args.quiet)
    say(f"run {exp.run_id} in process: preset {exp.learner.preset}, seed {exp.sim.seed}, "
        f"dir {run_dir}")  # fmt: skip
    view = progress_view(args.quiet, exp)
    try:
        with stop_signals_interrupt():
            code = run_in_process(
                exp, run_dir, checkpoint_every(exp.document), say, log_path(run_dir, "inproc"),
                show=None if view is None else view.update,
            )  # fmt: skip
    finally:
        if view is not None:
            view.close()
    if code == 0:
        print_results(run_dir / RESULTS)
        print_summary(run_dir)
    return code


def supervise(args: argparse.Namespace, exp: Experiment, run_dir: Path, stall_s: float) -> int:
    """Start the services, restart those that stop before the run ended, stop a stalled run,
    report; the exit code."""
    results_path = run_dir / RESULTS
    config_path = write_config(run_dir, exp)
    names = service_names(exp.sim.sim_processes)
    cmds, monitor_eps = service_commands(
        config_path, run_dir, args.listen, exp.sim.sim_processes, args.log_level
    )
    cmds["evaluator"] += viewer_args(exp)
    services = [Child(n, cmds[n], log_path(run_dir, n)) for n in names]
    # Several training envs keep no checkpoints: a restarted service could not catch up.
    restarts = args.restarts if exp.sim.train_envs == 1 else 0
    say = sayer(args.quiet)
    say(f"run {exp.run_id}: preset {exp.learner.preset}, seed {exp.sim.seed}, dir {run_dir}")
    interrupted = False
    failed: list[str] = []
    early: set[str] = set()  # exited 0 before the run ended, not restarted
    stall = ""
    total_steps = sum(t.steps for t in exp.sim.schedule.subtasks)
    # SIGTERM (a supervisor, `timeout`, compose) stops the run like Ctrl-C: services first.
    # And SIGINT always: a shell's background job (`... &`) inherits SIGINT ignored, which would
    # make `up` deaf to the SIGINT a sweep stops it with (it would be killed after the grace).
    # Once: the signals after the first are ignored while the services stop.
    monitor: Monitor | None = None
    progress = Progress(subtask_count=len(exp.sim.schedule.subtasks))
    view = progress_view(args.quiet, exp)
    watchdog = Watchdog(stall_s)
    with stop_signals_interrupt():
        try:
            for svc in services:
                svc.start()
            monitor = Monitor(exp.run_id, monitor_eps)
            last_print = 0.0
            grace_end = float("inf")
            disk: tuple[Any, ...] = ()
            disk_at = -float("inf")
            while True:
                monitor.drain(progress)
                run_over = results_path.exists()
                for svc in services:
                    code = svc.proc.poll() if svc.proc is not None else None
                    if code is None or code in FATAL_EXITS or svc.name in early:
                        continue
                    # Like compose's restart policy "on-failure": a crash restarts the service,
                    # which resumes from its checkpoint; a config error or a diverged network
                    # (FATAL_EXITS) would only fail again, so it is not retried. A clean exit
                    # before the results exist (a stray SIGTERM) leaves the others waiting for
                    # it forever: the same as a crash. (results.json is written before the
                    # evaluator says "done", so looking after the exit tells the two apart.)
                    if code == 0 and results_path.exists():
                        continue
                    if run_over:
                        continue
                    if svc.restarts >= restarts:
                        if code == 0:
                            early.add(svc.name)
                        continue
                    svc.restarts += 1
                    # Always shown, --quiet or not: a crash is news even when it is mended.
                    how = "exit 0 before the run ended" if code == 0 else describe_exit(code)
                    print(
                        f"trackshift up: the {svc.name} stopped ({how}); "
                        f"restarting it ({svc.restarts}/{restarts})",
                        file=sys.stderr,
                        flush=True,
                    )
                    svc.stop()
                    svc.start()
                codes = {s.name: s.proc.poll() for s in services if s.proc is not None}
                failed = [n for n, c in codes.items() if c not in (None, 0) or n in early]
                if run_over and codes.get("evaluator") == 0:
                    # The evaluator wrote the results and said so: a service that died after
                    # that lost nothing, and one still running gets a moment to exit by itself.
                    failed = []
                    if all(c is not None for c in codes.values()) or time.monotonic() > grace_end:
                        break
                    if grace_end == float("inf"):
                        grace_end = time.monotonic() + 10.0
                    time.sleep(0.1)
                    continue
                if failed or all(c == 0 for c in codes.values()):
                    break
                now = time.monotonic()
                if now - disk_at >= DISK_POLL_S:
                    disk, disk_at = disk_signature(run_dir), now
                restarted = sum(s.restarts for s in services)
                watchdog.observe((progress.signature(), disk, restarted))
                if watchdog.stalled():
                    stall = stall_message(progress, total_steps, stall_s, run_dir, now)
                    break
                if view is not None and now - last_print >= 0.5:
                    view.update(progress.status(exp.sim.train_envs))
                    last_print = now
                time.sleep(0.1)
        except KeyboardInterrupt:
            interrupted = True
            if view is not None:
                view.close()
            say("interrupted: stopping the services")
        finally:
            # A second signal must not cut the stop short (the services would lose their last
            # checkpoint and keep the run directory): from here on they are only ignored.
            for sig in STOP_SIGNALS:
                signal.signal(sig, ignore_stop_signals)
            if view is not None:
                view.close()
            if monitor is not None:
                monitor.close()
            for svc in reversed(services):
                svc.stop()
    if stall:
        print(stall, file=sys.stderr)
        return 1
    crashed = [s.name for s in services if s.name in failed and s.proc is not None
               and s.proc.returncode not in FATAL_EXITS]  # fmt: skip
    if crashed and restarts < args.restarts:
        # Said once, whichever services crashed.
        print(f"trackshift up: not restarted: {NO_RESTART}", file=sys.stderr)
    for name in failed:
        code = next(s.proc.returncode for s in services if s.name == name and s.proc)
        how = "exit 0 before the run ended" if name in early else describe_exit(code)
        print(
            f"trackshift up: the {name} failed ({how}); see {log_path(run_dir, name)}",
            file=sys.stderr,
        )
        _tail(log_path(run_dir, name))
    if interrupted:
        return 130
    if failed or not results_path.exists():
        if not failed:
            print(f"trackshift up: no results written in {run_dir}", file=sys.stderr)
        # A service that refused its config or its state file: the run cannot go on as it is.
        refused = any(s.proc.returncode == 2 for s in services if s.name in failed and s.proc)
        return 2 if refused else 1
    print_results(results_path)
    for line in _service_report(run_dir, services):
        print(line)
    print_summary(run_dir)
    return 0


def write_config(run_dir: Path, exp: Experiment) -> Path:
    """The run directory made and the resolved experiment written in it (``config.json``, what
    a resume compares with); its path."""
    run_dir.mkdir(parents=True, exist_ok=True)
    path = run_dir / CONFIG
    atomic_write_json(path, exp.document)
    return path


@contextlib.contextmanager
def stop_signals_interrupt() -> Iterator[None]:
    """SIGINT and SIGTERM raise KeyboardInterrupt once (`interrupt_once`) inside the block; the
    handlers before it are put back after it."""
    previous = {sig: signal.getsignal(sig) for sig in STOP_SIGNALS}
    try:
        for sig in STOP_SIGNALS:
            signal.signal(sig, interrupt_once)
        yield
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)


def print_results(results_path: Path, *, path: bool = True) -> None:
    """The paper-style table of a run's results, and (``path``) where they are."""
    from services.evaluator.results import results_table

    print(results_table(json.loads(results_path.read_text())))
    if path:
        print(f"results: {results_path}")


def print_summary(run_dir: Path) -> None:
    """Forgetting, backward transfer and the commands to run next, after the results table."""
    from trackshift.run.progress import summary_lines

    for line in summary_lines(json.loads((run_dir / RESULTS).read_text()), run_dir):
        print(line)


def progress_view(quiet: bool, exp: Experiment) -> ProgressView | None:
    """The progress display on stderr (bars on a terminal, plain lines elsewhere); None with
    ``--quiet``."""
    if quiet:
        return None
    return ProgressView(totals_of(exp), sys.stderr)


def sayer(quiet: bool) -> Callable[[str], None]:
    """Where progress lines go: stderr, or nowhere with ``--quiet``."""
    if quiet:
        return lambda _msg: None
    return lambda msg: print(msg, file=sys.stderr, flush=True)


def _check_listen(endpoints: Sequence[str]) -> None:
    """The extra ``--listen`` endpoints: well formed and free, or a `ConfigError` (exit 2)."""
    from protocol.session import check_listen_free

    try:
        check_listen_free(endpoints, "--listen")
    except ValueError as exc:
        raise ConfigError(str(exc)) from None


def _service_report(run_dir: Path, services: list[Child]) -> list[str]:
    """Restarts and rejected messages per service, from their stats files."""
    lines = []
    for svc in services:
        try:
            stats = json.loads(stats_path(run_dir, svc.name).read_text())
        except (OSError, ValueError):
            stats = {}
        rejected = stats.get("rejected", {})
        total = sum(rejected.values()) if isinstance(rejected, dict) else 0
        detail = ", ".join(f"{k} {v}" for k, v in sorted(rejected.items())) if total else ""
        lines.append(
            f"{svc.name}: {svc.restarts} restarts, {total} messages rejected"
            + (f" ({detail})" if detail else "")
        )
    return lines


def _tail(path: Path, lines: int = 15) -> None:
    try:
        text = path.read_text(errors="replace").splitlines()[-lines:]
    except OSError:
        return
    for line in text:
        print(f"  | {line}", file=sys.stderr)


if __name__ == "__main__":
    sys.exit(main())
