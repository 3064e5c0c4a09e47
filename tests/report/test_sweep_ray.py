"""``trackshift sweep --backend ray`` on a real one-machine Ray cluster on loopback: the same
results as the local backend, bit for bit, and a restarted sweep submits only what is missing."""

from __future__ import annotations

import json
import os
import shutil
import signal
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

from services.common.runlock import probe
from trackshift.run import ray_backend
from trackshift.run.sweep import main

ray = pytest.importorskip("ray")

LEARNED = ("subtasks", "overall", "matrix", "matrix_se", "transfer", "train_curve",
           "learning_curve", "boundaries")  # fmt: skip
"""What a run learned and measured in results.json (its run id and timing differ per run)."""
GRID = ["--presets", "qtable,qtable-speedy", "--seeds", "1,2", "--transport", "inproc"]
GRID += ["--train-steps", "300", "--eval-steps", "100", "--quiet"]


@pytest.fixture
def ray_cluster() -> Iterator[None]:
    """Two CPUs on 127.0.0.1, no dashboard; shut down whatever the test did."""
    ray.init(num_cpus=2, include_dashboard=False, _node_ip_address="127.0.0.1", log_to_driver=False)
    try:
        yield
    finally:
        ray.shutdown()


def _learned(run_dir: Path) -> dict[str, Any]:
    doc = json.loads((run_dir / "results.json").read_text())
    return {k: doc.get(k) for k in LEARNED}


@pytest.mark.slow
@pytest.mark.timeout(600)
def test_ray_sweep_equals_local_and_submits_only_the_missing_runs(
    tmp_path: Path, ray_cluster: None, monkeypatch: pytest.MonkeyPatch
) -> None:
    local, remote = tmp_path / "local", tmp_path / "ray"
    assert main([*GRID, "--jobs", "2", "--no-report", "--out", str(local)]) == 0
    # A sweep whose driver was killed after one run had come back: that run is in place.
    shutil.copytree(local / "qtable" / "seed1", remote / "qtable" / "seed1")
    submitted: list[tuple[str, int]] = []
    start = ray_backend.RayBackend.start

    def recording_start(self: ray_backend.RayBackend, *args: Any) -> ray_backend.RayHandle:
        submitted.append((args[2], args[3]))
        return start(self, *args)

    monkeypatch.setattr(ray_backend.RayBackend, "start", recording_start)
    code = main([*GRID, "--backend", "ray", "--cpus-per-run", "1", "--out", str(remote)])
    state = json.loads((remote / "sweep.json").read_text())
    assert code == 0, [(r["preset"], r["seed"], r["reason"], r["log_tail"]) for r in state["runs"]]
    assert ray.is_initialized()  # the sweep joined the test's cluster and left it running
    assert state["backend"] == "ray"
    assert [r["status"] for r in state["runs"]] == ["skipped", "done", "done", "done"]
    assert submitted == [("qtable", 2), ("qtable-speedy", 1), ("qtable-speedy", 2)]
    for preset in ("qtable", "qtable-speedy"):
        for seed in (1, 2):
            rel = Path(preset) / f"seed{seed}"
            assert _learned(remote / rel) == _learned(local / rel), rel
            assert _learned(local / rel)["matrix"], rel
    # What came back is the small files; the checkpoints stay in the worker's directory.
    run = remote / "qtable-speedy" / "seed1"
    for name in ("config.json", "episodes.csv", "metrics.csv", "logs/inproc.log"):
        assert (run / name).is_file(), name
    assert sorted(p.name for p in (run / "stats").iterdir())
    assert not (run / "checkpoints").exists() and not (run / "recordings").exists()
    work = remote / ".ray-work" / "qtable-speedy" / "seed1"
    assert (work / "results.json").is_file() and (work / "checkpoints").is_dir()
    assert "a Ray task" in (remote / "logs" / "qtable-speedy-seed1.log").read_text()
    md = (remote / "report" / "tables.md").read_text()
    assert "| qtable | 2 |" in md and "| qtable-speedy | 2 |" in md
    # Run again: everything is done, nothing is submitted.
    submitted.clear()
    assert main([*GRID, "--backend", "ray", "--out", str(remote)]) == 0
    assert submitted == []


def _parent_of(pid: int) -> int:
    # /proc/<pid>/stat: "pid (comm) state ppid ..."; comm may hold spaces, so split after ")".
    stat = Path(f"/proc/{pid}/stat").read_text()
    return int(stat.rsplit(")", 1)[1].split()[1])


@pytest.mark.slow
@pytest.mark.timeout(600)
def test_a_task_whose_worker_dies_is_retried_and_resumes(tmp_path: Path, ray_cluster: None) -> None:
    grid = ["--presets", "qtable", "--seeds", "1", "--transport", "inproc", "--no-report"]
    grid += ["--train-steps", "4000", "--eval-steps", "100", "--quiet"]
    local, remote = tmp_path / "local", tmp_path / "ray"
    codes: list[int] = []
    sweep = threading.Thread(
        target=lambda: codes.append(main([*grid, "--backend", "ray", "--out", str(remote)])),
        daemon=True,
    )
    sweep.start()
    work = remote / ".ray-work" / "qtable" / "seed1"
    up_pid = None
    deadline = time.monotonic() + 120
    while up_pid is None and time.monotonic() < deadline and sweep.is_alive():
        holder = probe(work, "up")
        if holder is not None and holder.pid and (work / "checkpoints").is_dir():
            up_pid = holder.pid
        time.sleep(0.05)
    assert up_pid is not None, "the task's up never got going"
    os.kill(_parent_of(up_pid), signal.SIGKILL)  # the Ray worker running the task
    sweep.join(300)
    assert not sweep.is_alive() and codes == [0], (remote / "sweep.json").read_text()
    log = (remote / "logs" / "qtable-seed1.log").read_text()
    assert log.count("(on ") == 2, log  # the worker log's header, once per attempt
    assert "resuming run" in log, log
    assert main([*grid, "--out", str(local)]) == 0
    rel = Path("qtable") / "seed1"
    assert _learned(remote / rel) == _learned(local / rel)
