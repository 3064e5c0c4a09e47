"""Run one experiment with ``trackshift up`` (three processes over Zenoh) and collect its figures.

The evaluator measures the training and evaluation rates itself (results.json ``timing``: first
training frame to the schedule's end, start-up excluded); each service writes its peak memory and,
in realtime runs, the simulator its clock quality (RUN/stats/<service>.json). Optionally every
service is sampled by py-spy while it runs (see :mod:`bench.profile_summary`).
"""

from __future__ import annotations

import json
import re
import resource
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

SERVICES = ("simulator", "learner", "evaluator")
REPO = Path(__file__).resolve().parents[1]
_PID = re.compile(r"\[pid (\d+)\]")


@dataclass(frozen=True)
class UpSpec:
    """One ``trackshift up`` run of the benchmark."""

    preset: str
    """Learner preset."""
    train_steps: int
    """Training steps of every sub-task (the paper schedule has three)."""
    eval_steps: int
    """Evaluation steps per frozen policy."""
    seed: int = 1
    """Experiment seed."""
    realtime: bool = False
    """Tick at 5 Hz instead of lockstep."""
    matrix: bool = False
    """Evaluate the task x policy matrix (off: only the paper's last-policy evaluations)."""
    curve_steps: int = 0
    """Learning-curve evaluation steps (0: none, the benchmark measures the loop alone)."""
    learner: dict[str, Any] = field(default_factory=dict)
    """``[learner]`` overrides."""
    experiment: dict[str, Any] = field(default_factory=dict)
    """Further ``[experiment]`` fields (e.g. ``train_envs``, ``sim_processes``)."""


def config_toml(spec: UpSpec) -> str:
    """The experiment file of ``spec`` (the options ``up`` has no flag for)."""
    lines = []
    if spec.experiment:
        lines.append("[experiment]")
        lines += [f"{k} = {json.dumps(v)}" for k, v in spec.experiment.items()]
    lines += [
        "[evaluator]",
        f"matrix = {'true' if spec.matrix else 'false'}",
        f"curve_steps = {spec.curve_steps}",
    ]
    if spec.learner:
        lines.append("[learner]")
        lines += [f"{k} = {json.dumps(v)}" for k, v in spec.learner.items()]
    return "\n".join(lines) + "\n"


def _service_pids(run_dir: Path) -> dict[str, int]:
    pids: dict[str, int] = {}
    for name in SERVICES:
        log = run_dir / "logs" / f"{name}.log"
        if log.is_file():
            m = _PID.search(log.read_text(errors="replace"))
            if m:
                pids[name] = int(m.group(1))
    return pids


def children_cpu_s() -> float:
    """CPU seconds (user + system) of this process's reaped children so far."""
    ru = resource.getrusage(resource.RUSAGE_CHILDREN)
    return ru.ru_utime + ru.ru_stime


def _read_json(path: Path) -> dict[str, Any] | None:
    try:
        data = json.loads(path.read_text())
    except (OSError, ValueError):
        return None
    return data if isinstance(data, dict) else None


def run_up(
    spec: UpSpec,
    run_dir: Path | None = None,
    *,
    profile_rate: int = 0,
    timeout_s: float = 900.0,
) -> dict[str, Any]:
    """Run ``spec`` and return its timing, memory and (realtime) clock figures.

    :param spec: what to run.
    :param run_dir: the run directory (default: a temporary one, removed afterwards).
    :param profile_rate: py-spy samples per second on every service (0: no profiling); the raw
        collapsed stacks land in RUN/profile/<service>.txt and their summary in the result.
    :param timeout_s: the run is stopped (and reported as failed) after this long.
    """
    own_dir = run_dir is None
    rd = Path(tempfile.mkdtemp(prefix="trackshift-bench-")) if own_dir else Path(run_dir)
    rd.mkdir(parents=True, exist_ok=True)
    cfg = rd.parent / f"{rd.name}.bench.toml"
    cfg.write_text(config_toml(spec))
    argv = [sys.executable, "-m", "trackshift", "up", "--config", str(cfg), "--quiet"]
    argv += ["--preset", spec.preset, "--seed", str(spec.seed), "--out", str(rd)]
    argv += ["--train-steps", str(spec.train_steps), "--eval-steps", str(spec.eval_steps)]
    if spec.realtime:
        argv.append("--realtime")
    out: dict[str, Any] = {"preset": spec.preset, "train_steps_per_subtask": spec.train_steps}
    out["eval_steps_per_policy"] = spec.eval_steps
    out["command"] = " ".join(["trackshift", *argv[3:]])
    t0 = time.perf_counter()
    cpu0 = children_cpu_s()
    proc = subprocess.Popen(argv, cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.STDOUT)
    spies: dict[str, subprocess.Popen[bytes]] = {}
    try:
        if profile_rate > 0:
            spies = _attach_spies(proc, rd, profile_rate)
        stdout, _ = proc.communicate(timeout=timeout_s)
    except subprocess.TimeoutExpired:
        # SIGINT is `up`'s Ctrl-C path, which stops the services in order (seen here: after
        # SIGTERM the services outlived it).
        proc.send_signal(signal.SIGINT)
        try:
            stdout, _ = proc.communicate(timeout=60)
        except subprocess.TimeoutExpired:
            proc.kill()
            stdout, _ = proc.communicate()
        out["error"] = f"timed out after {timeout_s:.0f} s"
    finally:
        cpu1 = children_cpu_s()  # before the spies are reaped: their CPU is not the run's
        for spy in spies.values():
            try:
                spy.wait(timeout=30)
            except subprocess.TimeoutExpired:
                spy.terminate()
                spy.wait()
    out["wall_s"] = round(time.perf_counter() - t0, 2)
    # `up` waits for its services, so they are counted among our children: CPU seconds of the
    # whole run (start-up included), a figure the machine's other load disturbs less than wall time.
    out["cpu_s_all_processes"] = round(cpu1 - cpu0, 2)
    out["returncode"] = proc.returncode
    results = _read_json(rd / "results.json")
    if proc.returncode != 0 or results is None:
        out.setdefault("error", f"trackshift up exited {proc.returncode}")
        out["output_tail"] = stdout.decode(errors="replace")[-2000:]
    else:
        out["timing"] = results.get("timing", {})
    stats: dict[str, Any] = {}
    for name in SERVICES:
        s = _read_json(rd / "stats" / f"{name}.json") or {}
        stats[name] = {"peak_rss_mib": s.get("peak_rss_mib")}
        if "realtime" in s:
            stats[name]["realtime"] = s["realtime"]
    out["services"] = stats
    if spies:
        from bench.profile_summary import summarise_file

        out["profile"] = {name: summarise_file(rd / "profile" / f"{name}.txt") for name in spies}
        out["profile_dir"] = str(rd / "profile")
    if own_dir and "error" not in out:
        shutil.rmtree(rd, ignore_errors=True)
    elif own_dir:
        out["run_dir_kept"] = str(rd)  # the logs of a failed run are the evidence
    cfg.unlink(missing_ok=True)
    return out


def _attach_spies(
    proc: subprocess.Popen[bytes], rd: Path, rate: int
) -> dict[str, subprocess.Popen[bytes]]:
    """Start ``py-spy record`` on each service as soon as its log names its pid."""
    pyspy = shutil.which("py-spy") or str(Path(sys.executable).with_name("py-spy"))
    (rd / "profile").mkdir(exist_ok=True)
    spies: dict[str, subprocess.Popen[bytes]] = {}
    deadline = time.monotonic() + 60
    while len(spies) < len(SERVICES) and proc.poll() is None and time.monotonic() < deadline:
        for name, pid in _service_pids(rd).items():
            if name in spies:
                continue
            cmd = [pyspy, "record", "--pid", str(pid), "--rate", str(rate), "--format", "raw"]
            cmd += ["--nonblocking", "-o", str(rd / "profile" / f"{name}.txt")]
            spies[name] = subprocess.Popen(
                cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL
            )
        time.sleep(0.05)
    return spies
