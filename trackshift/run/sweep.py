"""``trackshift sweep``: presets x seeds as parallel, independent ``trackshift up`` runs.

Each run is its own ``trackshift up`` subprocess (which picks its own run id and free loopback
ports) writing ``OUT/<preset>/seed<k>/``; with ``--transport inproc`` each ``up`` runs the three
services' cores in its own process (the same results, no Zenoh). The sweep

- resumes: a run whose ``results.json`` exists is skipped (``up`` writes it atomically, last); a
  run directory without one is a partial run, which ``up`` resumes from the services'
  checkpoints (the results equal an uninterrupted run's). ``up`` refuses (exit 2, the run
  failed, the differences in its log) a partial run of another experiment, e.g. when the sweep's
  options changed since; ``--fresh`` restores the old behaviour: partial runs are cleared and
  run from scratch (finished runs are still skipped), cleared as ``up --fresh`` clears: a
  directory holding files a run does not write, or in use, is not touched (the run failed);
- goes on after a failure, recording the exit code and the tail of the run's log in
  ``OUT/sweep.json`` (rewritten atomically at every change, so it survives a crash). Each ``up``
  supervises its run: it restarts a service that crashed or exited early, stops a run without
  progress for its stall timeout (``[experiment].stall_timeout`` in ``--config``, default
  300 s; exit 1, a failure here), and refuses a run directory another ``up`` holds (exit 2);
- shows progress (runs done / failed / running / pending, elapsed time) on stderr;
- stops cleanly on Ctrl-C or SIGTERM: each ``up`` gets SIGINT, which makes it stop its services
  in order, and is killed only if it has not exited after a grace period; further signals
  meanwhile are ignored, so they cannot cut that stop short; should the sweep be killed, each
  ``up`` gets SIGTERM and stops the same way;
- writes the aggregated report (``trackshift report``) into ``OUT/report/``.

Where the runs run is a backend's business (:class:`Backend`): ``local`` (the default) starts
each ``up`` as a subprocess here; ``ray`` (:mod:`trackshift.run.ray_backend`) submits each as a
Ray task and writes the files it returns into the same ``OUT/<preset>/seed<k>/``. What to run,
what to skip, sweep.json and the progress lines are the same for both.

Exit status: 0 when every run is done, 1 when some failed, 2 for bad options, 130 on Ctrl-C.
"""

from __future__ import annotations

import argparse
import contextlib
import shlex
import signal
import sys
import time
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol

from services.common.config_file import MAX_SEED, MAX_STEPS, ConfigError
from services.common.files import atomic_write_json
from services.common.options import add_list, add_log_level, add_out, add_set
from services.common.runlock import RunDirInUse, RunLock
from services.common.runtime import STOP_SIGNALS, interrupt_once, setup_logging
from trackshift.run.rundir import RESULTS, check_clearable, clear_run_dir, in_use, run_dir_of
from trackshift.run.supervisor import Child
from trackshift.run.up import TRANSPORTS

SCHEMA = "trackshift.sweep/1"
MAX_JOBS = 256
"""Largest ``--jobs`` (a typo guard: each run is three processes)."""
MAX_SEEDS = 1000
"""Most seeds of ``--seeds`` or ``--num-seeds`` (a typo guard: the grid is planned up front)."""
LOG_TAIL_LINES = 25
STOP_GRACE_S = 30.0
"""How long an interrupted ``up`` may take to stop its three services before it is killed."""
FRESH_INSTEAD = "choose another --out"
"""What a refused ``--fresh`` suggests besides removing the directory by hand."""
BACKENDS = ("local", "ray")
MAX_RETRIES = 100
"""Largest ``--max-retries`` (a typo guard)."""
RAY_WORK = ".ray-work"
"""The workers' run directories under ``--out`` when no ``--worker-dir`` is given."""


@dataclass(frozen=True)
class SweepConfig:
    """One sweep: the grid, the parallelism and what every run overrides."""

    presets: tuple[str, ...]
    """Learner presets, in the order they are run."""
    seeds: tuple[int, ...]
    """Experiment seeds; every preset runs with each."""
    out: Path
    """Sweep directory: runs at ``<out>/<preset>/seed<k>/``, logs, sweep.json, report/."""
    jobs: int = 1
    """How many ``up`` runs at once (each is three processes; the machine's cores bound it)."""
    schedule: str | None = None
    """``--schedule`` for every run (None: the experiment's default)."""
    train_steps: int | None = None
    """``--train-steps`` for every run."""
    eval_steps: int | None = None
    """``--eval-steps`` for every run."""
    config: Path | None = None
    """``--config`` experiment file for every run (the options above override it)."""
    sets: tuple[str, ...] = ()
    """``--set SECTION.KEY=VALUE`` overrides for every run, in order."""
    log_level: str = "INFO"
    """``--log-level`` of every run (and its services)."""
    up_command: tuple[str, ...] = (sys.executable, "-m", "trackshift", "up")
    """The command that runs one experiment; tests and wrappers may replace it."""
    report: bool = True
    """Write ``<out>/report/`` at the end."""
    quiet: bool = False
    """No progress lines."""
    fresh: bool = False
    """Clear a partial run's directory and run it from scratch instead of resuming it."""
    transport: str = "zenoh"
    """How each ``up`` wires its services (``up --transport``): ``zenoh`` (three processes) or
    ``inproc`` (the three cores in one process: the same results, one process per run)."""
    backend: str = "local"
    """Where the runs run: ``local`` subprocesses or ``ray`` tasks."""
    address: str | None = None
    """``ray``: the cluster's head (None: a one-machine cluster on loopback for this sweep)."""
    cpus_per_run: float = 2.0
    """``ray``: each task's ``num_cpus``."""
    max_retries: int = 2
    """``ray``: how often a task whose worker died is run again (resuming its checkpoints)."""
    worker_dir: Path | None = None
    """``ray``: the runs' directories on the workers (None: ``<out>/.ray-work``, which suits
    workers sharing the driver's filesystem, e.g. one machine)."""
    recordings: bool = False
    """``ray``: bring the runs' ``recordings/`` back too."""

    def __post_init__(self) -> None:
        if not self.presets or any(not p or "/" in p or p.startswith(".") for p in self.presets):
            raise ValueError(f"presets: need one or more preset names, got {list(self.presets)}")
        if len(set(self.presets)) != len(self.presets):
            raise ValueError(f"presets: listed twice in {list(self.presets)}")
        if not self.seeds or len(set(self.seeds)) != len(self.seeds):
            raise ValueError(f"seeds: need distinct seeds, got {list(self.seeds)}")
        bad = [s for s in self.seeds if not _is_int(s) or not 0 <= s <= MAX_SEED]
        if bad:
            raise ValueError(f"seeds: each an integer in 0..{MAX_SEED}, got {bad[0]!r}")
        if not _is_int(self.jobs) or not 1 <= self.jobs <= MAX_JOBS:
            raise ValueError(f"jobs: an integer in 1..{MAX_JOBS}, got {self.jobs!r}")
        for name in ("train_steps", "eval_steps"):
            value = getattr(self, name)
            if value is not None and (not _is_int(value) or not 1 <= value <= MAX_STEPS):
                flag = name.replace("_", "-")
                raise ValueError(f"{flag}: an integer in 1..{MAX_STEPS}, got {value!r}")
        if not self.up_command:
            raise ValueError("up_command: empty")
        if self.transport not in TRANSPORTS:
            raise ValueError(f"transport: one of {', '.join(TRANSPORTS)}, got {self.transport!r}")
        if self.backend not in BACKENDS:
            raise ValueError(f"backend: one of {', '.join(BACKENDS)}, got {self.backend!r}")
        cpus = self.cpus_per_run
        if isinstance(cpus, bool) or not isinstance(cpus, int | float) or not 0 < cpus <= 1024:
            raise ValueError(f"cpus-per-run: a number in (0, 1024], got {cpus!r}")
        if not _is_int(self.max_retries) or not 0 <= self.max_retries <= MAX_RETRIES:
            raise ValueError(
                f"max-retries: an integer in 0..{MAX_RETRIES}, got {self.max_retries!r}"
            )

    @property
    def work_root(self) -> Path:
        """``ray``: where the runs' directories lie on the workers."""
        return self.worker_dir if self.worker_dir is not None else self.out / RAY_WORK

    def overrides(self) -> list[str]:
        """The options every run gets besides preset, seed and run directory."""
        args: list[str] = []
        if self.config is not None:
            args += ["--config", str(self.config)]
        for item in self.sets:
            args += ["--set", item]
        if self.log_level != "INFO":
            args += ["--log-level", self.log_level]
        if self.schedule is not None:
            args += ["--schedule", self.schedule]
        if self.train_steps is not None:
            args += ["--train-steps", str(self.train_steps)]
        if self.eval_steps is not None:
            args += ["--eval-steps", str(self.eval_steps)]
        if self.transport != "zenoh":
            args += ["--transport", self.transport]
        return args


def _is_int(value: Any) -> bool:
    return isinstance(value, int) and not isinstance(value, bool)


@dataclass
class RunState:
    """One cell of the grid and what became of it."""

    preset: str
    seed: int
    run_dir: Path
    log: Path
    status: str = "pending"
    """pending | skipped (already done) | running | done | failed | interrupted"""
    exit_code: int | None = None
    elapsed_s: float | None = None
    log_tail: list[str] = field(default_factory=list)
    reason: str = ""
    resumed: bool = False
    """Started on a partial run's directory (``up`` resumes it)."""
    child: RunHandle | None = None
    """Its ``up`` (a process or a task) while it runs."""
    t0: float = 0.0

    def as_dict(self) -> dict[str, Any]:
        return {
            "preset": self.preset,
            "seed": self.seed,
            "run_dir": str(self.run_dir),
            "status": self.status,
            "exit_code": self.exit_code,
            "elapsed_s": None if self.elapsed_s is None else round(self.elapsed_s, 3),
            "log": str(self.log),
            "reason": self.reason,
            "resumed": self.resumed,
            "log_tail": self.log_tail,
        }


class RunHandle(Protocol):
    """One started run as the sweep's loop sees it, whichever backend runs it."""

    def describe(self) -> str:
        """What runs it, for the progress lines (``pid 123``, ``ray task ab12...``)."""
        ...

    def poll(self) -> int | None:
        """Its exit code once it finished (its files in place), None while it runs."""
        ...

    def ask_to_stop(self) -> None:
        """Ask it to stop cleanly (it saves its checkpoints)."""
        ...

    def wait(self, deadline: float) -> int | None:
        """Wait for it until ``deadline`` (``time.monotonic``), then kill it; its exit code."""
        ...

    def close(self) -> None:
        """Release what it holds here (its log file)."""
        ...


class Backend(Protocol):
    """Where the runs run: it starts one ``up`` and hands back its :class:`RunHandle`."""

    name: str

    def start(
        self, command: list[str], up_args: list[str], preset: str, seed: int, run_dir: Path,
        log: Path,
    ) -> RunHandle:  # fmt: skip
        """Start ``command + up_args`` with the run's ``--out``, its output in ``log``; the run's
        files end up in ``run_dir``."""
        ...

    def close(self) -> None:
        """Release the backend (a Ray cluster this sweep started is shut down)."""
        ...


@dataclass
class LocalHandle:
    """A run as a ``up`` subprocess of this process."""

    child: Child

    def describe(self) -> str:
        return f"pid {self.child.proc.pid}" if self.child.proc is not None else "not started"

    def poll(self) -> int | None:
        return self.child.poll()

    def ask_to_stop(self) -> None:
        self.child.ask_to_stop()

    def wait(self, deadline: float) -> int | None:
        return self.child.wait(deadline)

    def close(self) -> None:
        self.child.close_log()


class LocalBackend:
    """Each run an ``up`` subprocess here, writing straight into its run directory."""

    name = "local"

    def start(
        self, command: list[str], up_args: list[str], preset: str, seed: int, run_dir: Path,
        log: Path,
    ) -> LocalHandle:  # fmt: skip
        argv = [*command, *up_args, "--out", str(run_dir)]
        # SIGINT: `up` stops its services in order on it, like on a terminal's Ctrl-C.
        child = Child(f"{preset}-seed{seed}", argv, log, stop_signal=signal.SIGINT)
        child.start(header="$ " + shlex.join(argv) + "\n")
        return LocalHandle(child)

    def close(self) -> None:
        pass


def make_backend(cfg: SweepConfig) -> Backend:
    """The backend ``cfg`` asks for (RuntimeError naming how to install Ray when it is not)."""
    if cfg.backend == "ray":
        from trackshift.run.ray_backend import RayBackend

        return RayBackend(
            cfg.address,
            cfg.cpus_per_run,
            cfg.max_retries,
            cfg.work_root,
            cfg.recordings,
            STOP_GRACE_S,
        )
    return LocalBackend()


def plan(cfg: SweepConfig) -> list[RunState]:
    """The grid in order (preset-major), each marked skipped when its results exist."""
    states = []
    for preset in cfg.presets:
        for seed in cfg.seeds:
            run_dir = run_dir_of(cfg.out, preset, seed)
            state = RunState(preset, seed, run_dir, cfg.out / "logs" / f"{preset}-seed{seed}.log")
            if (run_dir / RESULTS).is_file():
                state.status = "skipped"
                state.reason = "results.json exists"
            states.append(state)
    return states


def _clear(run_dir: Path) -> str:
    """``--fresh``: clear a partial run's directory the way ``up --fresh`` does; why not, when it
    must not be (files a run does not write, or a process using it)."""
    lock = RunLock(run_dir, "up")
    try:
        check_clearable(run_dir, FRESH_INSTEAD)  # before the lock file is written there
        lock.acquire()  # no `up` may start there while it is cleared
        busy = in_use(run_dir)
        if busy is not None:
            return str(busy)
        clear_run_dir(run_dir, FRESH_INSTEAD)
    except (ConfigError, RunDirInUse, OSError) as exc:
        return str(exc)
    finally:
        lock.release()
    return ""


def _tail(path: Path, lines: int = LOG_TAIL_LINES) -> list[str]:
    try:
        return path.read_text(errors="replace").splitlines()[-lines:]
    except OSError:
        return []


class Sweep:
    """Runs a :class:`SweepConfig`; :meth:`run` returns the exit status."""

    def __init__(
        self,
        cfg: SweepConfig,
        say: Callable[[str], None] | None = None,
        backend: Backend | None = None,
    ) -> None:
        """:param cfg: the sweep
        :param say: where progress lines go (default stderr)
        :param backend: where the runs run (default: the one ``cfg.backend`` names, made when
            :meth:`run` starts and closed when it ends)
        """
        self.cfg = cfg
        self.backend = backend
        self.states = plan(cfg)
        self.t_start = time.monotonic()
        self.started_at = time.strftime("%Y-%m-%dT%H:%M:%S%z")
        self.interrupted = False
        self.say = say or (lambda msg: print(msg, file=sys.stderr, flush=True))

    # -- bookkeeping ----------------------------------------------------------------------
    def counts(self) -> dict[str, int]:
        c = {k: 0 for k in ("pending", "skipped", "running", "done", "failed", "interrupted")}
        for s in self.states:
            c[s.status] += 1
        return c

    def progress_line(self) -> str:
        c = self.counts()
        elapsed = int(time.monotonic() - self.t_start)
        finished = c["done"] + c["skipped"]
        return (
            f"sweep {elapsed // 3600:02d}:{elapsed // 60 % 60:02d}:{elapsed % 60:02d}  "
            f"done {finished}/{len(self.states)} (skipped {c['skipped']})  failed {c['failed']}  "
            f"running {c['running']}  pending {c['pending']}"
        )

    def write_state(self) -> None:
        cfg = self.cfg
        doc = {
            "schema": SCHEMA,
            "out": str(cfg.out),
            "presets": list(cfg.presets),
            "seeds": list(cfg.seeds),
            "jobs": cfg.jobs,
            "backend": cfg.backend,
            "overrides": cfg.overrides(),
            "up_command": list(cfg.up_command),
            "fresh": cfg.fresh,
            "started": self.started_at,
            "elapsed_s": round(time.monotonic() - self.t_start, 3),
            "interrupted": self.interrupted,
            "counts": self.counts(),
            "runs": [s.as_dict() for s in self.states],
        }
        atomic_write_json(cfg.out / "sweep.json", doc)

    # -- children -------------------------------------------------------------------------
    def _start(self, s: RunState) -> None:
        assert self.backend is not None
        work = (
            None
            if self.cfg.backend == "local"
            else run_dir_of(self.cfg.work_root, s.preset, s.seed)
        )
        present = [d for d in (s.run_dir, work) if d is not None and d.exists()]
        if self.cfg.fresh and present:
            # --fresh: a partial run (no results.json) starts over; a Ray run's worker
            # directory is cleared as this machine sees it (the whole of it on one machine).
            refused = next((r for r in map(_clear, present) if r), "")
            if refused:
                s.status, s.reason, s.exit_code = "failed", refused, None
                self.say(f"sweep: {s.preset} seed {s.seed} failed ({refused})")
                return
            s.resumed = False
        else:
            # `up` resumes a partial run from its checkpoints (or refuses another
            # experiment's, naming the differences in the log).
            s.resumed = (work or s.run_dir).exists()
        up_args = ["--preset", s.preset, "--seed", str(s.seed), "--quiet", *self.cfg.overrides()]
        s.log.parent.mkdir(parents=True, exist_ok=True)
        s.child = self.backend.start(
            list(self.cfg.up_command), up_args, s.preset, s.seed, s.run_dir, s.log
        )
        s.status, s.t0 = "running", time.monotonic()
        if not self.cfg.quiet:
            # A Ray task may wait in the cluster's queue for CPUs: it is submitted, not started.
            how = "resuming" if s.resumed else "started" if work is None else "submitted"
            where = f"{s.run_dir}" if work is None else f"{work} -> {s.run_dir}"
            self.say(f"sweep: {how} {s.preset} seed {s.seed} ({s.child.describe()}) -> {where}")

    def _finish(self, s: RunState, code: int) -> None:
        s.exit_code = code
        s.elapsed_s = time.monotonic() - s.t0
        if s.child is not None:
            s.child.close()
            s.child = None
        if self.interrupted:
            s.status, s.reason = "interrupted", "stopped by the sweep (Ctrl-C or SIGTERM)"
        elif code == 0 and (s.run_dir / RESULTS).is_file():
            s.status, s.reason = "done", ""
        else:
            s.status = "failed"
            s.reason = f"exit {code}" if code else "exit 0 but no results.json"
        if s.status != "done":
            s.log_tail = _tail(s.log)
        if not self.cfg.quiet or s.status == "failed":
            self.say(f"sweep: {s.preset} seed {s.seed} {s.status} ({s.reason or 'ok'})")

    def _poll(self) -> bool:
        changed = False
        for s in self.states:
            if s.child is not None and (code := s.child.poll()) is not None:
                self._finish(s, code)
                changed = True
        return changed

    def stop_children(self) -> None:
        """SIGINT every running ``up`` (its clean stop), then kill what outlives the grace."""
        self.interrupted = True
        running = [s.child for s in self.states if s.child is not None]
        for child in running:
            child.ask_to_stop()
        deadline = time.monotonic() + STOP_GRACE_S  # one grace for all: they stop together
        for s in self.states:
            if s.child is not None:
                code = s.child.wait(deadline)
                assert code is not None  # started
                self._finish(s, code)

    # -- the loop -------------------------------------------------------------------------
    def run(self) -> int:
        """Run the pending cells; the exit status (see the module's docstring)."""
        cfg = self.cfg
        cfg.out.mkdir(parents=True, exist_ok=True)
        c = self.counts()
        if not cfg.quiet:
            where = (
                "" if cfg.backend == "local" else f" as Ray tasks ({cfg.cpus_per_run:g} CPUs each)"
            )
            self.say(
                f"sweep: {len(self.states)} runs ({len(cfg.presets)} presets x "
                f"{len(cfg.seeds)} seeds), {c['skipped']} already done, {cfg.jobs} at a time"
                f"{where}, into {cfg.out}"
            )
        owned = self.backend is None
        if self.backend is None:
            if not any(s.status == "pending" for s in self.states):
                # Nothing to run: no cluster is started (or joined) for it.
                self.backend = LocalBackend()
            else:
                try:
                    self.backend = make_backend(cfg)
                except RuntimeError as exc:  # no Ray, or no cluster to be reached
                    self.say(f"trackshift sweep: {exc}")
                    return 2
        try:
            return self._loop()
        finally:
            if owned:
                self.backend.close()

    def _loop(self) -> int:
        cfg = self.cfg
        self.write_state()
        pending = [s for s in self.states if s.status == "pending"]
        last_print = 0.0
        with _sigterm_as_interrupt():
            try:
                while pending or any(s.child is not None for s in self.states):
                    changed = False
                    while pending and sum(s.child is not None for s in self.states) < cfg.jobs:
                        self._start(pending.pop(0))
                        changed = True
                    changed |= self._poll()
                    if changed:
                        self.write_state()
                    now = time.monotonic()
                    if not cfg.quiet and (changed or now - last_print >= 5.0):
                        self.say(self.progress_line())
                        last_print = now
                    time.sleep(0.2)
            except KeyboardInterrupt:
                self.say("sweep: interrupted, stopping the running experiments")
                self.stop_children()
                self.write_state()
                self.say(self.progress_line())
                return 130
        self.write_state()
        if not cfg.quiet:
            self.say(self.progress_line())
        if cfg.report:
            self._report()
        return 1 if self.counts()["failed"] else 0

    def _report(self) -> None:
        from trackshift.report.make import make_report

        dirs = [s.run_dir for s in self.states]
        report = make_report(dirs, self.cfg.out / "report")
        if report.runs:
            self.say(
                f"sweep: report of {len(report.runs)} run(s) in {self.cfg.out / 'report'} "
                f"(skipped {len(report.skipped)})"
            )
        else:
            self.say("sweep: no run finished, no report written")


@contextlib.contextmanager
def _sigterm_as_interrupt() -> Iterator[None]:
    """SIGTERM takes the Ctrl-C path, so the children are stopped, not orphaned; and only the
    first signal does: a second one while the children stop is ignored, so it cannot cut their
    stop short (``interrupt_once``)."""
    try:
        previous = {sig: signal.signal(sig, interrupt_once) for sig in STOP_SIGNALS}
    except ValueError:  # not the main thread: leave signals alone
        yield
        return
    try:
        yield
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="trackshift sweep",
        description="Run presets x seeds as parallel `trackshift up` runs into OUT/<preset>/"
        "seed<k>/, resuming where a previous sweep stopped, then report into OUT/report/.",
    )
    add_list(p, "--presets", required=True, help="learner presets, e.g. qtable,dqn-er")
    seeds = p.add_mutually_exclusive_group(required=True)
    add_list(seeds, "--seeds", item_type=int, metavar="S,S", help="the seeds, e.g. 1,2,3")
    seeds.add_argument(
        "--num-seeds",
        type=int,
        metavar="N",
        help="N seeds: --seed-base .. --seed-base + N - 1 (instead of --seeds)",
    )
    p.add_argument(
        "--seed-base",
        type=int,
        default=1,
        metavar="K",
        help="first seed of --num-seeds (default 1)",
    )
    p.add_argument(
        "--jobs",
        type=int,
        metavar="J",
        help="runs at once (default 1; with --backend ray every run is submitted at once and "
        "Ray runs as many as the cluster's CPUs hold)",
    )
    add_out(p, required=True, help="sweep directory")
    p.add_argument("--schedule", help="named schedule for every run")
    p.add_argument("--train-steps", type=int, metavar="N", help="training steps per sub-task")
    p.add_argument("--eval-steps", type=int, metavar="N", help="evaluation steps per policy")
    p.add_argument("--config", metavar="FILE", help="experiment file (TOML) for every run")
    add_set(p)
    p.add_argument(
        "--up-command",
        metavar="CMD",
        help="the command that runs one experiment (default: this Python's "
        "`-m trackshift up`); split like a shell line",
    )
    p.add_argument(
        "--fresh",
        action="store_true",
        help="clear partial runs and run them from scratch (default: resume them from their "
        "checkpoints); finished runs are skipped either way",
    )
    p.add_argument(
        "--transport",
        choices=TRANSPORTS,
        default="zenoh",
        help="how each run wires its services, as `up --transport`: zenoh (default, three "
        "processes a run) or inproc (one process a run, the same results)",
    )
    p.add_argument(
        "--backend",
        choices=BACKENDS,
        default="local",
        help="where the runs run: local (default, subprocesses here) or ray (Ray tasks on a "
        "cluster; needs the ray extra: pip install 'trackshift[ray]')",
    )
    ray = p.add_argument_group("--backend ray")
    ray.add_argument(
        "--address",
        metavar="ADDR",
        help="the Ray cluster's head, e.g. 127.0.0.1:6379 or auto (default: start a "
        "one-machine cluster on 127.0.0.1 for this sweep)",
    )
    ray.add_argument(
        "--cpus-per-run",
        type=float,
        default=2.0,
        metavar="N",
        help="CPUs each run's task asks Ray for (default 2)",
    )
    ray.add_argument(
        "--max-retries",
        type=int,
        default=2,
        metavar="N",
        help="times a run whose worker died is run again, resuming its checkpoints (default 2)",
    )
    ray.add_argument(
        "--worker-dir",
        metavar="DIR",
        help="where the runs' directories lie on the workers (default OUT/.ray-work, for "
        "workers sharing this machine's filesystem)",
    )
    ray.add_argument(
        "--recordings",
        action="store_true",
        help="bring the runs' recordings/ back too (default: the small result files only)",
    )
    p.add_argument("--no-report", action="store_true", help="do not write OUT/report/")
    p.add_argument("--quiet", action="store_true", help="only failures and the final summary")
    add_log_level(p)
    return p


def config_from_args(args: argparse.Namespace) -> SweepConfig:
    """The sweep an argument list describes (ValueError naming the option when it is wrong)."""
    presets = tuple(args.presets)
    if args.config is None and args.up_command is None:
        from services.learner.presets import PRESETS

        unknown = [p for p in presets if p not in PRESETS]
        if unknown:
            raise ValueError(f"presets: unknown {unknown}; known: {', '.join(PRESETS)}")
    if args.config is not None and not Path(args.config).is_file():
        raise ValueError(f"config: no such file {args.config}")
    if args.num_seeds is not None:
        if not 1 <= args.num_seeds <= MAX_SEEDS:
            raise ValueError(f"num-seeds: an integer in 1..{MAX_SEEDS}, got {args.num_seeds}")
        if not 0 <= args.seed_base <= MAX_SEED - args.num_seeds + 1:
            raise ValueError(
                "seed-base: the seeds seed-base .. seed-base + num-seeds - 1 must lie in "
                f"0..{MAX_SEED}, got seed-base {args.seed_base}"
            )
        seeds = tuple(range(args.seed_base, args.seed_base + args.num_seeds))
    else:
        if not 1 <= len(args.seeds) <= MAX_SEEDS:
            raise ValueError(f"seeds: 1..{MAX_SEEDS} seeds, got {len(args.seeds)}")
        seeds = tuple(args.seeds)
    up = tuple(shlex.split(args.up_command)) if args.up_command else SweepConfig.up_command
    ray_only = {"--address": args.address, "--worker-dir": args.worker_dir,
                "--recordings": args.recordings or None}  # fmt: skip
    given = [flag for flag, value in ray_only.items() if value is not None]
    if args.backend != "ray" and given:
        raise ValueError(f"{given[0]}: only with --backend ray")
    if args.backend == "ray":
        from trackshift.run.ray_backend import import_ray

        try:
            import_ray()
        except RuntimeError as exc:
            raise ValueError(str(exc)) from exc
    n_runs = len(presets) * len(seeds)
    jobs = args.jobs if args.jobs is not None else 1 if args.backend == "local" else n_runs
    cfg = SweepConfig(
        presets=presets,
        seeds=seeds,
        out=Path(args.out).resolve(),
        jobs=min(jobs, MAX_JOBS) if args.jobs is None else jobs,
        schedule=args.schedule,
        train_steps=args.train_steps,
        eval_steps=args.eval_steps,
        config=Path(args.config).resolve() if args.config else None,
        sets=tuple(args.sets),
        log_level=args.log_level,
        up_command=up,
        report=not args.no_report,
        quiet=args.quiet,
        fresh=args.fresh,
        transport=args.transport,
        backend=args.backend,
        address=args.address,
        cpus_per_run=args.cpus_per_run,
        max_retries=args.max_retries,
        worker_dir=Path(args.worker_dir).resolve() if args.worker_dir else None,
        recordings=args.recordings,
    )
    if args.up_command is None:
        _check_experiments(cfg)
    return cfg


def _check_experiments(cfg: SweepConfig) -> None:
    """Resolve every preset's experiment as ``up`` will, so that a broken ``--config`` or option
    is refused before any run starts, not once per run."""
    from services.common.config_file import check_document, load_document, merge, set_overrides
    from trackshift.experiment import resolve_experiment

    doc = load_document(cfg.config) if cfg.config is not None else check_document({})
    doc = merge(doc, set_overrides(cfg.sets))
    given = {"schedule": cfg.schedule, "train_steps": cfg.train_steps,
             "eval_steps": cfg.eval_steps}  # fmt: skip
    overrides = {k: v for k, v in given.items() if v is not None}
    for preset in cfg.presets:
        exp = {**overrides, "preset": preset, "seed": cfg.seeds[0], "run_id": "check"}
        resolve_experiment(merge(doc, {"experiment": exp}))


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(None if argv is None else list(argv))
    setup_logging("sweep", args.log_level)
    try:
        cfg = config_from_args(args)
    except ValueError as exc:
        print(f"trackshift sweep: {exc}", file=sys.stderr)
        return 2
    return Sweep(cfg).run()


if __name__ == "__main__":
    sys.exit(main())
