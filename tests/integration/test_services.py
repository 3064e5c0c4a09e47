"""The services started one by one (not through `up`), and a run under malformed traffic."""

from __future__ import annotations

import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import zenoh

from protocol.codec import encode
from protocol.keys import Keys
from protocol.messages import Command
from protocol.session import free_tcp_endpoint, zenoh_config
from tests.integration.conftest import ROOT, history_figures, load_results, run_cli

pytestmark = [pytest.mark.slow, pytest.mark.timeout(300)]

CONFIG = """
[experiment]
run_id = "{run_id}"
preset = "qtable"
seed = 3
train_steps = 2000
eval_steps = 300
"""


def test_services_started_one_by_one_complete_a_run(tmp_path: Path) -> None:
    cfg = tmp_path / "exp.toml"
    cfg.write_text(CONFIG.format(run_id="by-hand"))
    run_dir = tmp_path / "run"
    sim_ep, learner_ep = free_tcp_endpoint(), free_tcp_endpoint()
    common = ["--config", str(cfg), "--run-dir", str(run_dir)]
    cmds = {
        "simulator": ["-m", "services.simulator", *common, "--listen", sim_ep],
        "learner": ["-m", "services.learner", *common, "--listen", learner_ep, "--connect", sim_ep],
        "evaluator": [
            "-m",
            "services.evaluator",
            *common,
            "--connect",
            sim_ep,
            "--connect",
            learner_ep,
        ],
    }
    procs = {}
    try:
        for name, argv in cmds.items():
            log = open(tmp_path / f"{name}.log", "wb")  # noqa: SIM115
            procs[name] = subprocess.Popen([sys.executable, *argv], cwd=ROOT, stdout=log,
                                           stderr=subprocess.STDOUT)  # fmt: skip
            time.sleep(0.3)  # in order, as a user would type them
        for name in ("evaluator", "learner", "simulator"):
            assert procs[name].wait(timeout=240) == 0, (tmp_path / f"{name}.log").read_text()
    finally:
        for p in procs.values():
            if p.poll() is None:
                p.kill()
                p.wait()
    results = load_results(run_dir)
    assert results["run_id"] == "by-hand"
    assert len(results["subtasks"]) == 3
    assert all(s["last_policy"]["steps"] == 300 for s in results["subtasks"])


def garbage_payloads(rng: np.random.Generator) -> list[bytes]:
    valid = encode(Command(env="train", frame_seq=10**9, action=1, left=0.05, right=0.05,
                           policy_version=0))  # fmt: skip
    return [
        b"",
        b"not a message",
        rng.integers(0, 256, 64, dtype=np.uint8).tobytes(),
        valid[: len(valid) // 2],  # truncated
        valid.replace(b'"v":1', b'"v":9'),  # wrong version
        b"TSHF" + b"\xff\xff\xff\x7f" + b"{}",  # header length lies
        b"x" * (300 * 1024),  # oversized for every key these go to
        valid,  # a well-formed command for a frame that never existed (stale, ignored)
    ]


def test_malformed_payloads_at_every_key_leave_results_unchanged(tmp_path: Path) -> None:
    clean = run_cli(
        *("up", "--preset", "qtable", "--seed", "5", "--train-steps", "2000"),
        *("--eval-steps", "300", "--out", str(tmp_path / "clean"), "--quiet"),
    )
    assert clean.returncode == 0, clean.stderr[-3000:]

    ep = free_tcp_endpoint()
    run_id = "hostile-run"
    up = subprocess.Popen(
        [sys.executable, "-m", "trackshift", "up", "--preset", "qtable", "--seed", "5",
         "--train-steps", "2000", "--eval-steps", "300", "--run-id", run_id,
         "--out", str(tmp_path / "hostile"), "--listen", ep, "--quiet"],
        cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )  # fmt: skip
    k = Keys(run_id)
    keys = [k.cmd("train"), k.cmd("eval-0"), k.cmd("eval-1"), k.frame("train"),
            k.frame("eval-0"), k.subtask("train"), k.policy_announce(), k.eval_done(), k.stats(),
            k.eval_result(0)]  # fmt: skip
    rng = np.random.default_rng(0)
    sent = 0
    try:
        with zenoh.open(zenoh_config(connect=[ep])) as session:
            deadline = time.monotonic() + 240
            while up.poll() is None and time.monotonic() < deadline:
                for key in keys:
                    for payload in garbage_payloads(rng):
                        session.put(key, payload)
                        sent += 1
                for target in (k.control(), k.snapshot(0), f"{k.root}/learner/snapshot/x"):
                    for reply in session.get(target, payload=b"garbage", timeout=1.0):
                        _ = reply
                time.sleep(0.05)
        _out, err = up.communicate(timeout=60)
    finally:
        if up.poll() is None:
            up.kill()
            up.wait()
    assert up.returncode == 0, err[-3000:]
    assert sent > 0
    a, b = load_results(tmp_path / "clean"), load_results(tmp_path / "hostile")
    assert history_figures(a) == history_figures(b)
    assert [s["last_policy"] for s in a["subtasks"]] == [s["last_policy"] for s in b["subtasks"]]
    import json

    counted = 0
    for name in ("simulator", "learner", "evaluator"):
        stats = json.loads((tmp_path / "hostile" / "stats" / f"{name}.json").read_text())
        counted += sum(stats["rejected"].values())
    assert counted > 0
