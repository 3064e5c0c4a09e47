"""``trackshift sweep --backend ray``: every run of the grid a Ray task.

Each task runs ``trackshift up`` on its worker into a run directory there (a deterministic path,
so that a retried task resumes from the checkpoints its first attempt left), then returns the
run's small result files as plain bytes; the driver writes them atomically into
``OUT/<preset>/seed<k>/`` (results.json last: it marks the run done), so ``trackshift report``
reads a Ray sweep as it reads a local one. Only bytes, str, int and dict cross Ray's
serialisation, never objects of ours.

Ray is an optional extra (``pip install 'trackshift[ray]'``); it is imported only here, and as an
untyped module (it publishes no complete stubs), so the rest of the project type-checks without
it.
"""

from __future__ import annotations

import contextlib
import importlib
import shlex
import signal
import socket
import time
from pathlib import Path
from typing import Any

from services.common.files import atomic_write_bytes
from services.common.runlock import probe
from trackshift.run.rundir import (
    CONFIG,
    EPISODES,
    LOGS,
    METRICS,
    RECORDINGS,
    RESULTS,
    STATS,
    in_use,
    run_dir_of,
)
from trackshift.run.supervisor import Child

INSTALL_HINT = (
    "--backend ray needs Ray, an optional extra: pip install 'trackshift[ray]' "
    "(or pip install 'ray>=2.61,<2.62')"
)
FETCH_FILES = (CONFIG, EPISODES, METRICS)
"""The run's small files brought back to the driver (results.json is sent too, written last)."""
FETCH_DIRS = (STATS, LOGS)
MAX_FETCH_BYTES = 256 * 1024 * 1024
"""A task returns at most this much (a guard: Ray's object store holds it while in flight)."""
MAX_LOG_BYTES = 1024 * 1024
"""The tail of the worker's ``up`` log brought back with the files."""
GET_TIMEOUT_S = 120.0
"""How long the driver waits to fetch a finished task's result (it is ready: a bound only)."""
POLL_TIMEOUT_S = 0.0


def import_ray() -> Any:
    """The ``ray`` module, or RuntimeError with the install hint when it is not installed."""
    try:
        return importlib.import_module("ray")
    except ImportError as exc:
        raise RuntimeError(INSTALL_HINT) from exc


def run_on_worker(
    argv: list[str], work_dir: str, log_name: str, recordings: bool, grace_s: float
) -> dict[str, Any]:
    """The Ray task's body: run ``argv`` (``up ... --out work_dir``) and return its files.

    :param argv: the ``up`` command line, its ``--out`` being ``work_dir``
    :param work_dir: the run directory on the worker; a retried task finds its checkpoints there
    :param log_name: the name of the ``up`` log, kept beside ``work_dir`` (not inside it: ``up``
        owns that directory's contents)
    :param recordings: bring ``recordings/`` back too
    :param grace_s: how long an interrupted ``up`` may take to stop before it is killed
    :return: ``{"exit_code", "files": {relative path: bytes}, "log": bytes, "node": str,
        "truncated": bool}``
    """
    work = Path(work_dir)
    work.parent.mkdir(parents=True, exist_ok=True)
    log_path = work.parent / log_name
    # A retry after the worker died: the dead worker's `up` got SIGTERM from the kernel and is
    # saving its checkpoints; wait (bounded) until it let go of the directory, or the new `up`
    # would refuse it as in use.
    deadline = time.monotonic() + grace_s
    while busy(work) and time.monotonic() < deadline:
        time.sleep(0.2)
    child = Child(work.name, argv, log_path, stop_signal=signal.SIGINT)
    child.start(header=f"$ {shlex.join(argv)}  (on {socket.gethostname()})\n")
    try:
        # `up` bounds its own run (its stall timeout); polling keeps the task interruptible.
        while (code := child.poll()) is None:
            time.sleep(0.2)
    except KeyboardInterrupt:
        # ray.cancel(): `up` stops its services in order on SIGINT, as on a terminal's Ctrl-C.
        child.ask_to_stop()
        child.wait(time.monotonic() + grace_s)
        raise
    finally:
        child.close_log()
    files, truncated = collect_files(work, recordings)
    log = log_path.read_bytes()[-MAX_LOG_BYTES:] if log_path.is_file() else b""
    return {
        "exit_code": int(code),
        "files": files,
        "log": log,
        "node": socket.gethostname(),
        "truncated": truncated,
    }


def busy(run_dir: Path) -> bool:
    """Whether a live ``up`` or service holds ``run_dir``.

    :param run_dir: a run directory on this worker
    """
    return probe(run_dir, "up") is not None or in_use(run_dir) is not None


def collect_files(run_dir: Path, recordings: bool) -> tuple[dict[str, bytes], bool]:
    """A run directory's small files as ``{relative path: bytes}``, and whether some were left
    out for :data:`MAX_FETCH_BYTES`.

    :param run_dir: the run directory on the worker
    :param recordings: include ``recordings/`` (large; off by default)
    """
    paths = [run_dir / name for name in (*FETCH_FILES, RESULTS)]
    for name in (*FETCH_DIRS, *((RECORDINGS,) if recordings else ())):
        d = run_dir / name
        if d.is_dir():
            paths += sorted(p for p in d.rglob("*") if p.is_file())
    files: dict[str, bytes] = {}
    total, truncated = 0, False
    for p in paths:
        if not p.is_file():
            continue
        size = p.stat().st_size
        if total + size > MAX_FETCH_BYTES:
            truncated = True
            continue
        files[p.relative_to(run_dir).as_posix()] = p.read_bytes()
        total += size
    return files, truncated


def write_files(run_dir: Path, files: dict[str, bytes]) -> None:
    """Write a task's files into the driver's run directory, each atomically, results.json last
    (the sweep and ``report`` take its presence as the run being complete).

    :param run_dir: ``OUT/<preset>/seed<k>`` on the driver
    :param files: relative POSIX path -> content, as :func:`collect_files` made them
    """
    root = run_dir.resolve()
    for rel in sorted(files, key=lambda r: r == RESULTS):
        target = (root / rel).resolve()
        if not target.is_relative_to(root) or target == root:
            raise ValueError(f"a task returned a path outside its run directory: {rel!r}")
        atomic_write_bytes(target, files[rel])


class RayHandle:
    """One submitted task, seen by the sweep's loop like a local ``up`` process."""

    def __init__(self, ray: Any, ref: Any, run_dir: Path, log: Path) -> None:
        self.ray = ray
        self.ref = ref
        self.run_dir = run_dir
        self.log = log
        self.code: int | None = None

    def describe(self) -> str:
        return f"ray task {self.ref.task_id().hex()[:12]}"

    def poll(self) -> int | None:
        if self.code is None:
            ready, _ = self.ray.wait([self.ref], timeout=POLL_TIMEOUT_S)
            if ready:
                self.code = self._collect()
        return self.code

    def _collect(self) -> int:
        ray = self.ray
        try:
            doc = ray.get(self.ref, timeout=GET_TIMEOUT_S)
        except ray.exceptions.TaskCancelledError:
            self._log("the task was cancelled\n")
            return 130
        except ray.exceptions.RayError as exc:
            # The worker died more often than max_retries allows, or the task raised.
            self._log(f"the task failed: {type(exc).__name__}: {exc}\n")
            return 1
        self._log(doc["log"].decode(errors="replace"))
        if doc["truncated"]:
            self._log("sweep: some files were over the size bound and not brought back\n")
        try:
            write_files(self.run_dir, doc["files"])
        except (OSError, ValueError) as exc:
            self._log(f"sweep: could not write the run's files: {exc}\n")
            return 1
        return int(doc["exit_code"])

    def _log(self, text: str) -> None:
        self.log.parent.mkdir(parents=True, exist_ok=True)
        with open(self.log, "a", encoding="utf-8") as f:
            f.write(text)

    def ask_to_stop(self) -> None:
        if self.code is None:
            with contextlib.suppress(Exception):  # already finished or gone: nothing to stop
                self.ray.cancel(self.ref)

    def wait(self, deadline: float) -> int:
        if self.code is None:
            timeout = max(0.1, deadline - time.monotonic())
            ready, _ = self.ray.wait([self.ref], timeout=timeout)
            if ready:
                self.code = self._collect()
            else:
                with contextlib.suppress(Exception):
                    self.ray.cancel(self.ref, force=True)
                self._log("sweep: the task did not stop within the grace period, killed\n")
                self.code = 130
        return self.code

    def close(self) -> None:
        pass


class RayBackend:
    """Submits each run as a Ray task; connects to ``address`` or starts a one-machine cluster
    on loopback (never on every interface)."""

    name = "ray"

    def __init__(
        self,
        address: str | None,
        cpus_per_run: float,
        max_retries: int,
        worker_dir: Path,
        recordings: bool,
        grace_s: float,
    ) -> None:
        """:param address: ``ray start``'s head (``127.0.0.1:6379``, ``auto``), None: start a
            local cluster for this sweep
        :param cpus_per_run: each task's ``num_cpus`` (what Ray schedules by)
        :param max_retries: how often a task whose worker died is run again
        :param worker_dir: where the runs' directories lie on the workers
        :param recordings: bring ``recordings/`` back too
        :param grace_s: how long a cancelled run may take to stop
        """
        self.ray = import_ray()
        self.worker_dir = worker_dir
        self.recordings = recordings
        self.grace_s = grace_s
        self.started = False
        if not self.ray.is_initialized():
            try:
                if address is None:
                    # Loopback only: a cluster for this sweep is no service for the network.
                    self.ray.init(
                        _node_ip_address="127.0.0.1",
                        include_dashboard=False,
                        log_to_driver=False,
                    )
                else:
                    self.ray.init(address=address, log_to_driver=False)
            except Exception as exc:  # Ray raises ConnectionError, ValueError, its own errors
                where = f"the Ray cluster at {address}" if address else "a local Ray cluster"
                raise RuntimeError(f"could not reach {where}: {exc}") from exc
            self.started = True
        # retry_exceptions=False: a run that fails is recorded as failed (as locally); only a
        # worker's death is retried, and the retry resumes from the same worker directory.
        self.remote = self.ray.remote(
            num_cpus=cpus_per_run, max_retries=max_retries, retry_exceptions=False
        )(run_on_worker)

    def start(
        self, command: list[str], up_args: list[str], preset: str, seed: int, run_dir: Path,
        log: Path,
    ) -> RayHandle:  # fmt: skip
        work = run_dir_of(self.worker_dir, preset, seed)
        argv = [*command, *up_args, "--out", str(work)]
        with open(log, "ab") as f:
            f.write(f"$ {shlex.join(argv)}  (a Ray task)\n".encode())
        ref = self.remote.remote(argv, str(work), f"{work.name}.log", self.recordings, self.grace_s)
        return RayHandle(self.ray, ref, run_dir, log)

    def close(self) -> None:
        if self.started:
            self.ray.shutdown()
            self.started = False
