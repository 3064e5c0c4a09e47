"""A program attached to a run, forging messages on the run's keys, changes nothing.

A clean run and a run with a hostile Zenoh session attached (``up --listen``) that sends what
used to crash the simulator (opens of an unknown track and of a file path), hang the run (a
final frame from the future), end it midway (an early ``RunDone``) or make the evaluator score
the wrong thing (a contradicting sub-task event, the untrained policy announced as sub-task 0's)
end with the same results; the services count what they refused.
"""

from __future__ import annotations

import dataclasses
import json
import queue
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import pytest
import zenoh

from protocol.codec import decode, encode
from protocol.keys import Keys
from protocol.messages import (
    EnvControl,
    EnvControlReply,
    Frame,
    PolicyAnnounce,
    RunDone,
    SubtaskEvent,
)
from protocol.session import PUT_OPTIONS, free_tcp_endpoint, zenoh_config
from tests.integration.conftest import ROOT, load_results, run_cli

ARGS = ["--preset", "qtable", "--train-steps", "300", "--eval-steps", "50", "--seed", "1"]


def _figures(results: dict[str, Any]) -> dict[str, Any]:
    """Everything but the run id, the wall-clock timing and the rejection counts."""
    return {k: v for k, v in results.items() if k not in ("run_id", "timing", "rejected")}


def _logs(run_dir: Path) -> str:
    return "\n".join(f"--- {p.name}\n{p.read_text()[-3000:]}"
                     for p in sorted((run_dir / "logs").glob("*.log")))  # fmt: skip


def _control(session: zenoh.Session, keys: Keys, request: EnvControl) -> list[EnvControlReply]:
    replies = session.get(keys.control(), payload=encode(request), timeout=10.0)
    return [decode(r.ok.payload.to_bytes(), EnvControlReply) for r in replies if r.ok]


def _attack(session: zenoh.Session, keys: Keys, seen: Frame, earlier: Frame) -> list[str]:
    """Send every forgery once, while training runs; the refusals the simulator answered."""
    put = lambda key, msg: session.put(key, encode(msg), **PUT_OPTIONS)  # noqa: E731
    # A final frame from the future (and one further on), then a changed copy of a frame
    # already consumed.
    for ahead in (50, 120):
        put(keys.frame("train"), dataclasses.replace(
            seen, seq=seen.seq + ahead, first=False, terminated=True, truncated=False,
            subtask_end=False, reward=-1.0, applied_action=1))  # fmt: skip
    put(keys.frame("train"), dataclasses.replace(earlier, progress=earlier.progress + 1.0))
    # The run's end, midway.
    put(keys.eval_done(), RunDone(ok=True, reason="complete", results_path=""))
    # Sub-task 1 on another track, and the untrained policy passed off as sub-task 0's.
    wrong = SubtaskEvent(
        env="train",
        kind="start",
        index=1,
        track="slalom",
        steps=300,
        overrides={},
        at_step=300,
        count=3,
    )
    put(keys.subtask("train"), wrong)
    put(keys.policy_announce(), PolicyAnnounce(version=0, kind="qtable", step=0, subtask=0,
                                               reason="subtask_end"))  # fmt: skip
    # More bad opens than `up --restarts` allows crashes, and a path.
    errors = []
    for track in [*(f"no-such-track-{i}" for i in range(6)), str(ROOT / "pyproject.toml")]:
        request = EnvControl(op="open", env="eval-x", track=track, overrides={}, seed=1)
        replies = _control(session, keys, request)
        assert len(replies) == 1 and not replies[0].ok, replies
        errors.append(replies[0].error)
    return errors


@pytest.mark.slow
@pytest.mark.timeout(600)
def test_forged_messages_change_nothing(tmp_path: Path) -> None:
    clean = run_cli("up", *ARGS, "--out", str(tmp_path / "clean"), "--quiet", timeout=240)
    assert clean.returncode == 0, clean.stderr[-3000:]

    run_dir = tmp_path / "hostile"
    listen = free_tcp_endpoint()
    up = subprocess.Popen(
        [sys.executable, "-m", "trackshift", "up", *ARGS, "--out", str(run_dir), "--quiet",
         "--listen", listen],
        cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )  # fmt: skip
    errors: list[str] = []
    try:
        deadline = time.monotonic() + 120  # a safety net against a hang, not a measure
        while not (run_dir / "config.json").is_file() and time.monotonic() < deadline:
            assert up.poll() is None, up.communicate()
            time.sleep(0.05)
        run_id = json.loads((run_dir / "config.json").read_text())["experiment"]["run_id"]
        keys = Keys(run_id)
        frames: queue.Queue[bytes] = queue.Queue()
        session = None
        while session is None and time.monotonic() < deadline:
            try:  # the simulator listens once its process is up
                session = zenoh.open(zenoh_config(connect=[listen]))
            except zenoh.ZError:
                time.sleep(0.2)
        assert session is not None
        with session:
            sub = session.declare_subscriber(
                keys.frame("train"), lambda s: frames.put(s.payload.to_bytes())
            )
            try:
                history: dict[int, Frame] = {}
                while time.monotonic() < deadline:
                    try:
                        frame = decode(frames.get(timeout=0.5), Frame)
                    except queue.Empty:
                        assert up.poll() is None, up.communicate()
                        continue
                    history.setdefault(frame.seq, frame)
                    if frame.seq >= 3:  # training has begun: attack
                        errors = _attack(session, keys, frame, history[min(history)])
                        break
                assert errors, "training never began"
                assert up.wait(timeout=300) == 0, _logs(run_dir)
            finally:
                sub.undeclare()
    finally:
        if up.poll() is None:
            up.kill()
            up.wait()
    assert all("unknown track" in e for e in errors), errors

    # Same results as the clean run of the same seed.
    assert _figures(load_results(run_dir)) == _figures(load_results(tmp_path / "clean"))
    # and the refusals are counted where they happened
    stats = {n: json.loads((run_dir / "stats" / f"{n}.json").read_text())
             for n in ("simulator", "learner", "evaluator")}  # fmt: skip
    sim, learner, evaluator = (stats[n]["rejected"] for n in ("simulator", "learner", "evaluator"))
    assert sim.get("control_refused", 0) >= 7 and sim.get("premature_done") == 1, stats
    assert learner.get("premature_done") == 1, stats
    # counted per arrival: on a loaded machine the one forged frame once reached the learner
    # twice (this test's session is a peer joining the run's peers), so at least one count
    assert learner.get("conflicting_duplicate", 0) >= 1, stats
    assert stats["learner"]["frames_ahead"] >= 2, stats
    assert evaluator.get("schedule_mismatch") == 1, stats
    assert evaluator.get("announce_mismatch") == 1, stats
    assert evaluator.get("conflicting_duplicate", 0) >= 1, stats
    assert stats["evaluator"]["frames_ahead"] >= 2, stats
    assert load_results(run_dir)["rejected"]["evaluator"] == evaluator
