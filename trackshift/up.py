"""``trackshift up``: the whole experiment on this machine, like ``docker compose up``.

Starts the simulator, the learner and the evaluator as separate OS processes on loopback (each
the same command a user runs by hand), watches their progress over Zenoh, prints the paper-style
table at the end and stops everything cleanly, on Ctrl-C too. Exit status: 0 when the run
completed, 1 when a service failed, 2 for a bad config or option (nothing started), 130 on Ctrl-C.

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
import queue
import shutil
import signal
import subprocess
import sys
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, Any

from protocol.keys import TRAIN_ENV, Keys, simulator_service
from services.common.config_file import (
    MAX_SEED,
    MAX_STEPS,
    ConfigError,
    check_document,
    integer,
    load_document,
    merge,
    section,
)
from services.common.runtime import atomic_write_json
from services.common.statefile import EVALUATOR_FILE, LEARNER_FILE, StateFileError
from trackshift.experiment import Experiment, resolve_experiment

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
    p.add_argument("--algorithm", choices=("dqn", "double"), help="deep presets: DQN or double")
    p.add_argument("--schedule", help="named schedule (paper, appearance, crossed, or [schedules])")
    p.add_argument("--world", help="named world: default or ideal")
    p.add_argument("--train-steps", type=int, help="training steps of every sub-task")
    p.add_argument("--eval-steps", type=int, help="evaluation steps per frozen policy")
    p.add_argument("--seed", type=int, help="experiment seed")
    p.add_argument("--run-id", help="run id (default: <preset>-s<seed>-<random>)")
    p.add_argument("--run-dir", help="run directory (default: runs/<run id>)")
    p.add_argument("--realtime", action="store_true", default=None, help="tick at 5 Hz")
    p.add_argument(
        "--listen",
        action="append",
        default=[],
        metavar="ENDPOINT",
        help="extra Zenoh endpoint the simulator listens on, so an outside program can attach "
        "(e.g. tcp/127.0.0.1:7447); repeatable",
    )
    p.add_argument(
        "--restarts",
        type=int,
        default=5,
        help="times a crashed service is restarted (from its checkpoint) before the run is "
        "given up (default 5; 0 = never)",
    )
    p.add_argument(
        "--fresh",
        action="store_true",
        help="clear the run directory first and start over (default: a partial run of the same "
        "experiment there is resumed from its checkpoints; another experiment's is refused)",
    )
    p.add_argument("--quiet", action="store_true", help="no progress lines")
    return p


def experiment_document(args: argparse.Namespace) -> dict[str, Any]:
    """The experiment document from ``--config`` and the command-line overrides."""
    doc = load_document(args.config) if args.config else check_document({})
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


RUN_ENTRIES = frozenset({"checkpoints", "config.json", "episodes.csv", "logs", "recordings",
                         "results.json", "snapshots", "state", "stats", "traces"})  # fmt: skip
"""What a run writes into its directory (besides the services' ``.<name>.*.tmp`` files)."""
RESUME_STATE = ("checkpoints", "snapshots", "state")
"""The entries a service resumes from."""


def _flatten(value: Any, path: str, out: dict[str, Any]) -> None:
    if isinstance(value, dict):
        for key, item in value.items():
            _flatten(item, f"{path}.{key}" if path else str(key), out)
    elif isinstance(value, list):
        for i, item in enumerate(value):
            _flatten(item, f"{path}[{i}]", out)
        if not value:
            out[path] = []
    else:
        out[path] = value


def document_differences(stored: dict[str, Any], new: dict[str, Any]) -> list[str]:
    """The fields where two resolved experiment documents differ, the run id left aside, as
    ``"experiment.seed: 3 in the run directory, 4 now"``."""
    flat: list[dict[str, Any]] = []
    for doc in (stored, new):
        out: dict[str, Any] = {}
        _flatten(json.loads(json.dumps(doc)), "", out)  # tuples and lists alike, as in JSON
        out.pop("experiment.run_id", None)
        flat.append(out)
    old, now = flat
    missing = object()
    diffs = []
    for key in sorted(set(old) | set(now)):
        a, b = old.get(key, missing), now.get(key, missing)
        if a != b:
            was = "unset" if a is missing else json.dumps(a)
            becomes = "unset" if b is missing else json.dumps(b)
            diffs.append(f"{key}: {was} in the run directory, {becomes} now")
    return diffs


def _is_run_entry(path: Path) -> bool:
    name = path.name
    return name in RUN_ENTRIES or (name.startswith(".") and name.endswith(".tmp"))


def clear_run_dir(run_dir: Path) -> bool:
    """``--fresh``: remove a run directory; False when there was none.

    :raises ConfigError: it holds something a run does not write (a mistyped ``--run-dir``
        must not cost anyone their files).
    """
    if not run_dir.exists():
        return False
    if not run_dir.is_dir():
        raise ConfigError(f"--run-dir: {run_dir} is not a directory")
    foreign = sorted(p.name for p in run_dir.iterdir() if not _is_run_entry(p))
    if foreign:
        raise ConfigError(
            f"--fresh: {run_dir} holds files a run does not write ({', '.join(foreign[:5])}); "
            "not clearing it: remove it yourself or choose another --run-dir"
        )
    shutil.rmtree(run_dir)
    return True


def resume_experiment(
    run_dir: Path, exp: Experiment, run_id_given: str | None = None
) -> tuple[Experiment, bool]:
    """The experiment to run in ``run_dir``: ``exp`` in a new directory, or the one stored in
    the directory's ``config.json`` (its run id with it) when that is the same experiment.

    :param run_id_given: the run id the options or the file asked for, if any: it must then be
        the stored one.
    :returns: (experiment, whether a partial run is resumed)
    :raises ConfigError: the directory holds another experiment (the differences named), a run's
        files without a config.json, a realtime run, or a run with several training envs.
    """
    config_path = run_dir / "config.json"
    hint = "choose another --run-dir, or pass --fresh to clear it and start over"
    if not config_path.is_file():
        state = [name for name in RESUME_STATE if (run_dir / name).exists()]
        if state:
            raise ConfigError(
                f"{run_dir} holds a run's state ({', '.join(state)}) but no config.json, so "
                f"which experiment it belongs to is unknown; {hint}"
            )
        return exp, False
    try:
        stored = resolve_experiment(json.loads(config_path.read_text()))
    except (OSError, ValueError) as exc:  # ConfigError is a ValueError
        raise ConfigError(f"{config_path}: not a usable experiment ({exc}); {hint}") from exc
    problems = document_differences(stored.document, exp.document)
    if run_id_given is not None and run_id_given != stored.run_id:
        problems.insert(0, f"run id: {stored.run_id} in the run directory, {run_id_given} now")
    if problems:
        more = f"; and {len(problems) - 6} more" if len(problems) > 6 else ""
        shown = "; ".join(problems[:6]) + more
        raise ConfigError(f"{run_dir} holds a partial run of another experiment ({shown}); {hint}")
    if stored.sim.realtime and any((run_dir / n).exists() for n in RESUME_STATE):
        raise ConfigError(
            f"{run_dir} holds a partial realtime run, which cannot resume (the wall clock does "
            f"not checkpoint the training env); {hint}"
        )
    if stored.sim.train_envs > 1:
        raise ConfigError(
            f"{run_dir} holds a partial run: a run with train_envs > 1 cannot be resumed (no "
            "checkpoints); rerun with --fresh"
        )
    return stored, True


def resume_note(run_dir: Path, exp: Experiment) -> str:
    """One line on where a resumed run picks up (the simulator's checkpoint and action log)."""
    from services.simulator.journal import ACTION_LOG, ActionLog, latest_checkpoint

    total = sum(t.steps for t in exp.sim.schedule.subtasks)
    head = f"trackshift up: resuming run {exp.run_id} in {run_dir}"
    ckpt = latest_checkpoint(run_dir / "state") if (run_dir / "state").is_dir() else None
    if ckpt is None:
        return f"{head}: no checkpoint yet, training starts at step 0 of {total}"
    _, _, step, seq = ckpt.stem.split("-")
    logged = sum(1 for s, _ in ActionLog.read(run_dir / "state" / ACTION_LOG) if s >= int(seq))
    where = int(step) + logged
    files = (("learner", LEARNER_FILE), ("evaluator", EVALUATOR_FILE))
    others = [name for name, path in files if (run_dir / path).is_file()]
    them = f"; the {' and the '.join(others)} from their own checkpoints" if others else ""
    return (
        f"{head}: training from step {where} of {total} (simulator checkpoint at step "
        f"{int(step)} + {logged} logged actions){them}"
    )


@dataclass
class Service:
    name: str
    argv: list[str]
    log_path: Path
    proc: subprocess.Popen[bytes] | None = None
    log: IO[bytes] | None = None
    restarts: int = 0

    def start(self) -> None:
        self.log_path.parent.mkdir(parents=True, exist_ok=True)
        self.log = open(self.log_path, "ab")  # noqa: SIM115 (closed in stop())
        # Its own process group: Ctrl-C reaches `up`, which stops the services in order. And
        # should `up` itself die (even by SIGKILL), the kernel sends the service SIGTERM.
        self.proc = subprocess.Popen(
            self.argv,
            stdout=self.log,
            stderr=subprocess.STDOUT,
            start_new_session=True,
            preexec_fn=_terminate_with_parent,
        )

    def stop(self, timeout: float = 10.0) -> None:
        if self.proc is not None and self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
            try:
                self.proc.wait(timeout)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
        if self.log is not None:
            self.log.close()
            self.log = None


def service_commands(
    config_path: Path, run_dir: Path, extra_listen: Sequence[str], sim_processes: int = 1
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
        argv += ["--listen", endpoints[name]]
        if shard == 0:
            for ep in extra_listen:
                argv += ["--listen", ep]
        for other in names[:i]:
            argv += ["--connect", endpoints[other]]
        cmds[name] = argv
    return cmds, [endpoints[n] for n in names]


@dataclass
class Progress:
    """What the monitor has heard, for the progress line."""

    step: int = 0
    subtask: int = 0
    epsilon: float = 1.0
    rate: float = 0.0
    returns: list[float] = field(default_factory=list)
    subtask_count: int = 0
    track: str = ""
    evals: int = 0
    done: bool = False

    def line(self) -> str:
        mean = sum(self.returns) / len(self.returns) if self.returns else float("nan")
        return (
            f"sub-task {self.subtask + 1}/{self.subtask_count or '?'} {self.track:<8} "
            f"step {self.step:>7}  eps {self.epsilon:.3f}  {self.rate:7.0f} steps/s  "
            f"recent returns {mean:8.2f}  evaluations {self.evals}/{self.subtask_count or '?'}"
        )


class Monitor:
    """A Zenoh session of `up`'s own, listening to stats, events and results."""

    def __init__(self, run_id: str, connect: list[str]) -> None:
        from protocol.session import open_session, zenoh_config

        self.keys = Keys(run_id)
        self.inbox: queue.Queue[tuple[str, bytes]] = queue.Queue()
        self.session = open_session(zenoh_config(connect=connect), retries=20)
        k = self.keys

        def push(kind: str) -> Any:
            return lambda s: self.inbox.put((kind, s.payload.to_bytes()))

        self.subs = [
            self.session.declare_subscriber(k.stats(), push("stats")),
            self.session.declare_subscriber(k.subtask(TRAIN_ENV), push("subtask")),
            self.session.declare_subscriber(k.any_eval_result(), push("result")),
            self.session.declare_subscriber(k.eval_done(), push("done")),
        ]

    def drain(self, progress: Progress) -> None:
        from protocol.codec import decode
        from protocol.errors import ProtocolError
        from protocol.messages import EvalResult, LearnerStats, RunDone, SubtaskEvent

        while True:
            try:
                kind, payload = self.inbox.get_nowait()
            except queue.Empty:
                return
            try:
                if kind == "stats":
                    s = decode(payload, LearnerStats)
                    progress.step, progress.subtask = s.step, s.subtask
                    progress.epsilon, progress.rate = s.epsilon, s.steps_per_s
                    progress.returns = list(s.recent_returns)
                elif kind == "subtask":
                    e = decode(payload, SubtaskEvent)
                    progress.subtask_count = e.count
                    if e.kind == "start":
                        progress.subtask, progress.track = e.index, e.track
                elif kind == "result":
                    decode(payload, EvalResult)
                    progress.evals += 1
                elif kind == "done":
                    decode(payload, RunDone)
                    progress.done = True
            except ProtocolError:
                continue  # the services count rejections; the monitor only shows progress

    def close(self) -> None:
        for s in self.subs:
            s.undeclare()
        self.session.close()


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(None if argv is None else list(argv))
    try:
        if not 0 <= args.restarts <= MAX_RESTARTS:
            raise ConfigError(f"--restarts: an integer in 0..{MAX_RESTARTS}, got {args.restarts}")
        _check_listen(args.listen)
        doc = experiment_document(args)
        exp = resolve_experiment(doc)
        run_dir = Path(args.run_dir or Path("runs") / exp.run_id).resolve()
        results_path = run_dir / "results.json"
        if args.fresh:
            if clear_run_dir(run_dir):
                print(f"trackshift up: --fresh: cleared {run_dir}", file=sys.stderr)
        elif results_path.exists():
            print(f"trackshift up: the run in {run_dir} is already complete", file=sys.stderr)
            from services.evaluator.results import results_table

            print(results_table(json.loads(results_path.read_text())))
            return 0
        else:
            given = section(doc, "experiment").get("run_id")
            exp, resumed = resume_experiment(run_dir, exp, given)
            if resumed:
                # Always shown, --quiet or not: the run goes on from its checkpoints.
                print(resume_note(run_dir, exp), file=sys.stderr, flush=True)
    except (ConfigError, StateFileError) as exc:
        print(f"trackshift up: {exc}", file=sys.stderr)
        return 2
    run_dir.mkdir(parents=True, exist_ok=True)
    config_path = run_dir / "config.json"
    atomic_write_json(config_path, exp.document)
    names = service_names(exp.sim.sim_processes)
    cmds, monitor_eps = service_commands(config_path, run_dir, args.listen, exp.sim.sim_processes)
    services = [Service(n, cmds[n], run_dir / "logs" / f"{n}.log") for n in names]
    # Several training envs keep no checkpoints: a restarted service could not catch up.
    restarts = args.restarts if exp.sim.train_envs == 1 else 0
    say = (lambda *_: None) if args.quiet else (lambda msg: print(msg, file=sys.stderr, flush=True))
    say(f"run {exp.run_id}: preset {exp.learner.preset}, seed {exp.sim.seed}, dir {run_dir}")
    interrupted = False
    failed: list[str] = []
    # SIGTERM (a supervisor, `timeout`, compose) stops the run like Ctrl-C: services first.
    signal.signal(signal.SIGTERM, signal.default_int_handler)
    # And SIGINT always: a shell's background job (`... &`) inherits SIGINT ignored, which would
    # make `up` deaf to the SIGINT a sweep stops it with (it would be killed after the grace).
    signal.signal(signal.SIGINT, signal.default_int_handler)
    monitor: Monitor | None = None
    progress = Progress(subtask_count=len(exp.sim.schedule.subtasks))
    try:
        for svc in services:
            svc.start()
        monitor = Monitor(exp.run_id, monitor_eps)
        last_print = 0.0
        grace_end = float("inf")
        while True:
            monitor.drain(progress)
            run_over = (run_dir / "results.json").exists()
            for svc in services:
                code = svc.proc.poll() if svc.proc is not None else None
                # Like compose's restart policy "on-failure": a crash restarts the service,
                # which resumes from its checkpoint; a config error or a diverged network
                # (FATAL_EXITS) would only fail again, so it is not retried.
                retry = not run_over and svc.restarts < restarts
                if code not in (None, 0, *FATAL_EXITS) and retry:
                    svc.restarts += 1
                    # Always shown, --quiet or not: a crash is news even when it is mended.
                    print(
                        f"trackshift up: the {svc.name} stopped ({_describe_exit(code)}); "
                        f"restarting it ({svc.restarts}/{restarts})",
                        file=sys.stderr,
                        flush=True,
                    )
                    svc.stop()
                    svc.start()
            codes = {s.name: s.proc.poll() for s in services if s.proc is not None}
            failed = [n for n, c in codes.items() if c not in (None, 0)]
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
            if now - last_print >= 1.0:
                say(progress.line())
                last_print = now
            time.sleep(0.1)
    except KeyboardInterrupt:
        interrupted = True
        say("interrupted: stopping the services")
    finally:
        if monitor is not None:
            monitor.close()
        for svc in reversed(services):
            svc.stop()
    crashed = [s.name for s in services if s.name in failed and s.proc is not None
               and s.proc.returncode not in FATAL_EXITS]  # fmt: skip
    if crashed and restarts < args.restarts:
        # Said once, whichever services crashed.
        print(f"trackshift up: not restarted: {NO_RESTART}", file=sys.stderr)
    for name in failed:
        code = next(s.proc.returncode for s in services if s.name == name and s.proc)
        print(
            f"trackshift up: the {name} failed ({_describe_exit(code)}); "
            f"see {run_dir / 'logs' / name}.log",
            file=sys.stderr,
        )
        _tail(run_dir / "logs" / f"{name}.log")
    if interrupted:
        return 130
    if failed or not results_path.exists():
        if not failed:
            print(f"trackshift up: no results written in {run_dir}", file=sys.stderr)
        # A service that refused its config or its state file: the run cannot go on as it is.
        refused = any(s.proc.returncode == 2 for s in services if s.name in failed and s.proc)
        return 2 if refused else 1
    from services.evaluator.results import results_table

    print(results_table(json.loads(results_path.read_text())))
    print(f"results: {results_path}")
    for line in _service_report(run_dir, services):
        print(line)
    return 0


def _check_listen(endpoints: Sequence[str]) -> None:
    """The extra ``--listen`` endpoints: well formed and free, or a `ConfigError` (exit 2)."""
    from protocol.session import check_listen_free

    try:
        check_listen_free(endpoints, "--listen")
    except ValueError as exc:
        raise ConfigError(str(exc)) from None


def _service_report(run_dir: Path, services: list[Service]) -> list[str]:
    """Restarts and rejected messages per service, from their stats files."""
    lines = []
    for svc in services:
        try:
            stats = json.loads((run_dir / "stats" / f"{svc.name}.json").read_text())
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


def _terminate_with_parent() -> None:
    """In the child before exec: SIGTERM when the parent (`up`) dies (Linux prctl)."""
    import ctypes

    pr_set_pdeathsig = 1
    # Not Linux: the services then outlive a killed `up`, as plain child processes do.
    with contextlib.suppress(OSError, AttributeError):
        ctypes.CDLL(None, use_errno=True).prctl(pr_set_pdeathsig, signal.SIGTERM)


def _describe_exit(code: int | None) -> str:
    if code is not None and code < 0:
        try:
            return f"killed by {signal.Signals(-code).name}"
        except ValueError:
            return f"killed by signal {-code}"
    return f"exit {code}"


def _tail(path: Path, lines: int = 15) -> None:
    try:
        text = path.read_text(errors="replace").splitlines()[-lines:]
    except OSError:
        return
    for line in text:
        print(f"  | {line}", file=sys.stderr)


if __name__ == "__main__":
    sys.exit(main())
