"""Two runs on one Zenoh network at once stay apart: run ids are the only thing between them.

Both runs' simulator, learner and evaluator are clients of one `trackshift router`. Run A must
finish with exactly the results it has alone (run B, with another seed, changed nothing), no
service of either run may have rejected a message (nobody received the other run's traffic as
malformed input), and a spy subscribed to run A's key space must see none of run B's keys.
"""

from __future__ import annotations

import contextlib
import json
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Any

import pytest
import zenoh

from protocol.keys import Keys
from protocol.session import zenoh_config
from tests.deploy.helpers import REPO, free_port, router_process
from tests.integration.conftest import up_here

SERVICES = ("simulator", "learner", "evaluator")

EXPERIMENT = """[experiment]
run_id = "{run_id}"
preset = "qtable"
seed = {seed}
train_steps = 1000
eval_steps = 200
[evaluator]
matrix = false
"""

RUN_A, SEED_A = "iso-run-a", 1
# Another seed as well as another id: had B's frames or commands reached A, A's figures would move.
RUN_B, SEED_B = "iso-run-b", 2


def start_run(
    tmp_path: Path, name: str, run_id: str, seed: int, router: str
) -> dict[str, subprocess.Popen[bytes]]:
    """Start one run's three services by hand, each a client of ``router``.

    :param tmp_path: where the experiment file, the run directory and the logs go.
    :param name: the folder name of this run under ``tmp_path``.
    :param run_id: the run id (the key space ``trackshift/<run_id>/**``).
    :param seed: the experiment seed.
    :param router: the router's endpoint, ``tcp/127.0.0.1:PORT``.
    """
    base = tmp_path / name
    base.mkdir()
    config = base / "exp.toml"
    config.write_text(EXPERIMENT.format(run_id=run_id, seed=seed))
    procs: dict[str, subprocess.Popen[bytes]] = {}
    for service in SERVICES:
        with open(base / f"{service}.log", "wb") as log:
            procs[service] = subprocess.Popen(
                [sys.executable, "-m", "trackshift", service, "--config", str(config),
                 "--run-dir", str(base / "run"), "--mode", "client", "--connect", router],
                cwd=REPO, stdout=log, stderr=subprocess.STDOUT, start_new_session=True,
            )  # fmt: skip
    return procs


def wait_run(tmp_path: Path, name: str, procs: dict[str, subprocess.Popen[bytes]]) -> None:
    """Wait for every service of a run and require exit 0, showing the log of one that failed."""
    for service, proc in procs.items():
        code = proc.wait(timeout=400)
        log = (tmp_path / name / f"{service}.log").read_text(errors="replace")
        assert code == 0, f"{name} {service} exited {code}:\n{log[-3000:]}"


def kill_all(procs: list[subprocess.Popen[bytes]]) -> None:
    """Kill whatever of ``procs`` still runs (each in its own process group), and reap it."""
    for proc in procs:
        if proc.poll() is None:
            with contextlib.suppress(ProcessLookupError):
                os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()


def comparable(results: dict[str, Any]) -> dict[str, Any]:
    """The results without ``timing`` (wall-clock figures, the only part not seeded)."""
    return {k: v for k, v in results.items() if k != "timing"}


def results(tmp_path: Path, name: str) -> dict[str, Any]:
    """One run's results.json."""
    return dict(json.loads((tmp_path / name / "run" / "results.json").read_text()))


def rejected(tmp_path: Path, name: str) -> dict[str, Any]:
    """Every service's rejection counts of one run, from its stats file."""
    out = {}
    for service in SERVICES:
        stats = json.loads((tmp_path / name / "run" / "stats" / f"{service}.json").read_text())
        out[service] = stats["rejected"]
    return out


class Spy:
    """Keys (and whether a payload names another run) seen by subscribers of a session."""

    def __init__(self, other_run: str) -> None:
        self.lock = threading.Lock()
        self.keys: dict[str, set[str]] = {}
        self.count: dict[str, int] = {}
        self.mentions: set[str] = set()
        self.needle = other_run.encode()
        # first and last arrival (monotonic s) per run root, to show the runs overlapped
        self.span: dict[str, tuple[float, float]] = {}

    def handler(self, label: str) -> Any:
        def on_sample(sample: zenoh.Sample) -> None:
            key = str(sample.key_expr)
            payload = sample.payload.to_bytes()
            now = time.monotonic()
            root = "/".join(key.split("/")[:2])
            with self.lock:
                first, _ = self.span.get(root, (now, now))
                self.span[root] = (first, now)
                self.keys.setdefault(label, set()).add(key)
                self.count[label] = self.count.get(label, 0) + 1
                if self.needle in payload:
                    self.mentions.add(key)

        return on_sample


@pytest.mark.slow
@pytest.mark.timeout(900)
def test_two_runs_on_one_router_do_not_see_each_other(tmp_path: Path) -> None:
    procs: list[subprocess.Popen[bytes]] = []
    try:
        # A alone first, in process: the reference figures for seed 1 (the same cores as over
        # Zenoh, tests/integration/test_transports.py).
        (tmp_path / "solo").mkdir()
        config = tmp_path / "solo" / "exp.toml"
        config.write_text(EXPERIMENT.format(run_id=RUN_A, seed=SEED_A))
        solo = up_here("--config", str(config), "--out", str(tmp_path / "solo" / "run"),
                       "--transport", "inproc", "--quiet")  # fmt: skip
        assert solo.returncode == 0, solo.stderr[-3000:]

        shared_ep = f"tcp/127.0.0.1:{free_port()}"
        spy = Spy(RUN_B)
        with (
            router_process(["--listen", shared_ep]),
            zenoh.open(zenoh_config(mode="client", connect=[shared_ep])) as session,
        ):
            subs = [
                session.declare_subscriber(Keys(RUN_A).everything(), spy.handler("a")),
                # Everything under trackshift/: both runs must really have been on this router.
                session.declare_subscriber("trackshift/**", spy.handler("all")),
                session.liveliness().declare_subscriber(
                    Keys(RUN_A).everything(), spy.handler("a-alive"), history=True
                ),
            ]
            try:
                run_a = start_run(tmp_path, "a", RUN_A, SEED_A, shared_ep)
                run_b = start_run(tmp_path, "b", RUN_B, SEED_B, shared_ep)
                procs += [*run_a.values(), *run_b.values()]
                wait_run(tmp_path, "a", run_a)
                wait_run(tmp_path, "b", run_b)
            finally:
                for sub in subs:
                    sub.undeclare()
    finally:
        kill_all(procs)

    solo_results, a_results, b_results = (results(tmp_path, n) for n in ("solo", "a", "b"))
    assert a_results["run_id"] == RUN_A and b_results["run_id"] == RUN_B
    assert comparable(a_results) == comparable(solo_results), "run B changed run A's figures"
    # B trained on its own seed (otherwise equal figures above would prove little about traffic)
    assert comparable(b_results)["subtasks"] != comparable(a_results)["subtasks"]

    for name in ("a", "b"):
        assert rejected(tmp_path, name) == {s: {} for s in SERVICES}, name

    root_a, root_b = Keys(RUN_A).root + "/", Keys(RUN_B).root + "/"
    seen_a = spy.keys.get("a", set()) | spy.keys.get("a-alive", set())
    assert spy.count.get("a", 0) > 0 and spy.keys.get("a-alive"), "the spy heard nothing of run A"
    assert all(key.startswith(root_a) for key in seen_a), sorted(seen_a)
    assert not [key for key in seen_a if key.startswith(root_b)]
    assert not spy.mentions, f"run A's samples that name run B: {sorted(spy.mentions)}"
    # Both runs used the shared router, and every key on it belongs to exactly one of them.
    seen_all = spy.keys.get("all", set())
    assert any(k.startswith(root_a) for k in seen_all)
    assert any(k.startswith(root_b) for k in seen_all)
    assert all(k.startswith((root_a, root_b)) for k in seen_all), sorted(seen_all)
    # ... and they were on it at the same time
    (a_first, a_last), (b_first, b_last) = spy.span[root_a[:-1]], spy.span[root_b[:-1]]
    assert a_first < b_last and b_first < a_last, spy.span
