"""`trackshift up` and `trackshift simulator` with several training envs: what does not need the
learner side. A shard outside ``sim_processes`` is refused before any session opens, ``up``
launches one simulator process per shard (``--shard k``) in its chain of endpoints, and a
partial run directory of a run with ``train_envs`` > 1 is refused (no checkpoints to resume
from). The end-to-end run with N = 2 / 4 lives with the learner's side."""

from __future__ import annotations

import json
import queue
import subprocess
import sys
import time
from pathlib import Path

import pytest
import zenoh

from protocol.codec import decode, encode
from protocol.keys import Keys
from protocol.messages import Command, EnvControl, EnvControlReply, Frame, RunDone, SubtaskEvent
from protocol.session import free_tcp_endpoint, zenoh_config
from services.common.config_file import ConfigError
from tests.integration.conftest import ROOT, run_cli
from trackshift.experiment import resolve_experiment
from trackshift.run.rundir import resume_experiment
from trackshift.run.up import service_commands, service_names, shard_of

SHARDED = """
[experiment]
run_id = "sharded"
train_envs = 2
sim_processes = 2
train_steps = 100
eval_steps = 50
"""
SHARDED_DOC = {"experiment": {"run_id": "sharded", "train_envs": 2, "sim_processes": 2,
                              "train_steps": 100, "eval_steps": 50}}  # fmt: skip
"""The same experiment as a document."""


def _config(tmp_path: Path, text: str = SHARDED) -> Path:
    path = tmp_path / "exp.toml"
    path.write_text(text)
    return path


@pytest.mark.timeout(120)
@pytest.mark.parametrize(
    "text, shard",
    [(SHARDED, "5"), (SHARDED, "2"), (SHARDED, "-1"), ('[experiment]\nrun_id = "one"\n', "1")],
)
def test_simulator_refuses_a_shard_outside_sim_processes(
    tmp_path: Path, text: str, shard: str
) -> None:
    proc = run_cli("simulator", "--config", str(_config(tmp_path, text)), "--shard", shard,
                   timeout=100)  # fmt: skip
    assert proc.returncode == 2, proc.stderr
    assert "--shard" in proc.stderr and "sim_processes" in proc.stderr, proc.stderr
    assert "Traceback" not in proc.stderr


def test_up_starts_one_simulator_per_shard_in_the_chain(tmp_path: Path) -> None:
    assert service_names() == ("simulator", "learner", "evaluator")
    names = service_names(3)
    assert names == ("simulator", "simulator-1", "simulator-2", "learner", "evaluator")
    assert [shard_of(n) for n in names] == [0, 1, 2, None, None]
    cfg, run_dir = tmp_path / "config.json", tmp_path / "run"
    cmds, monitor = service_commands(cfg, run_dir, ["tcp/127.0.0.1:7999"], sim_processes=3)
    assert list(cmds) == list(names)

    def flag(argv: list[str], name: str) -> list[str]:
        return [argv[i + 1] for i, a in enumerate(argv) if a == name]

    listen = {n: flag(cmds[n], "--listen")[0] for n in names}
    assert len(set(listen.values())) == len(names)  # each its own endpoint
    assert monitor == [listen[n] for n in names]  # the monitor hears everyone
    for i, name in enumerate(names):
        argv = cmds[name]
        service = argv[argv.index("-m") + 2]
        assert service == ("simulator" if name.startswith("simulator") else name)
        assert flag(argv, "--shard") == ([] if shard_of(name) in (0, None) else [str(i)])
        assert flag(argv, "--connect") == [listen[n] for n in names[:i]]  # those before it
        assert ("tcp/127.0.0.1:7999" in flag(argv, "--listen")) == (name == "simulator")
        assert flag(argv, "--run-dir") == [str(run_dir)]
    # one simulator: the commands of before, without --shard
    one, _ = service_commands(cfg, run_dir, [])
    assert list(one) == ["simulator", "learner", "evaluator"]
    assert all("--shard" not in argv for argv in one.values())


def test_a_partial_run_with_several_envs_is_not_resumed(tmp_path: Path) -> None:
    exp = resolve_experiment(SHARDED_DOC)
    assert exp.sim.train_envs == 2 and exp.sim.sim_processes == 2
    run_dir = tmp_path / "run"
    assert resume_experiment(run_dir, exp) == (exp, False)  # a new directory: a new run
    run_dir.mkdir()
    (run_dir / "config.json").write_text(json.dumps(exp.document))
    # config.json re-resolves to the same experiment (the schedule stored unsplit)...
    again = resolve_experiment(json.loads((run_dir / "config.json").read_text()))
    assert again.document == exp.document
    assert again.sim.env_schedule() == exp.sim.env_schedule()
    # ... but there is nothing to resume it from
    message = r"train_envs > 1 cannot be resumed \(no checkpoints\); rerun with --fresh"
    with pytest.raises(ConfigError, match=message):
        resume_experiment(run_dir, exp)
    # another experiment is still refused as such, naming the difference
    other = resolve_experiment({"experiment": {**SHARDED_DOC["experiment"], "seed": 9}})
    with pytest.raises(ConfigError, match=r"experiment\.seed"):
        resume_experiment(run_dir, other)


@pytest.mark.timeout(120)
def test_up_on_a_partial_run_with_several_envs_exits_2(tmp_path: Path) -> None:
    run_dir = tmp_path / "run"
    run_dir.mkdir()
    exp = resolve_experiment(SHARDED_DOC)
    (run_dir / "config.json").write_text(json.dumps(exp.document))
    proc = run_cli("up", "--config", str(_config(tmp_path)), "--out", str(run_dir),
                   "--quiet", timeout=100)  # fmt: skip
    assert proc.returncode == 2, proc.stderr
    assert "cannot be resumed (no checkpoints); rerun with --fresh" in proc.stderr
    assert not (run_dir / "logs").exists()  # nothing was started


DRIVEN = """
[experiment]
run_id = "{run_id}"
train_envs = 3
sim_processes = 2
train_steps = 6
resend_after = 0.5
"""


@pytest.mark.timeout(240)
def test_two_simulator_shards_serve_their_envs_to_a_driver(tmp_path: Path) -> None:
    """Two real simulator processes (shards 0 and 1 of three envs) and a test session posing as
    the learner and the evaluator: each env runs the whole schedule at 6 // 3 = 2 steps a
    sub-task on the shard that owns it, only shard 0 answers the control queryable, both exit
    on the run's end with nothing rejected."""
    run_id = "driven-shards"
    cfg = _config(tmp_path, DRIVEN.format(run_id=run_id))
    run_dir = tmp_path / "run"
    k = Keys(run_id)
    eps = [free_tcp_endpoint(), free_tcp_endpoint()]
    common = ["-m", "trackshift", "simulator", "--config", str(cfg), "--run-dir", str(run_dir)]
    argvs = [
        [*common, "--listen", eps[0]],
        [*common, "--shard", "1", "--listen", eps[1], "--connect", eps[0]],
    ]
    procs: list[subprocess.Popen[bytes]] = []

    def logs() -> str:
        return "\n".join(f"--- shard {i}:\n" + (tmp_path / f"shard{i}.log").read_text()[-2000:]
                         for i in range(len(procs)))  # fmt: skip

    inbox: queue.Queue[tuple[str, bytes]] = queue.Queue()
    try:
        for i, argv in enumerate(argvs):
            with open(tmp_path / f"shard{i}.log", "wb") as log:  # the child has its own copy
                procs.append(subprocess.Popen([sys.executable, *argv], cwd=ROOT, stdout=log,
                                              stderr=subprocess.STDOUT))  # fmt: skip
        with zenoh.open(zenoh_config(connect=eps)) as session:
            subs = [
                session.declare_subscriber(
                    k.any_frame(), lambda s: inbox.put(("frame", s.payload.to_bytes()))
                ),
                session.declare_subscriber(
                    k.any_subtask(), lambda s: inbox.put(("event", s.payload.to_bytes()))
                ),
            ]

            def alive() -> set[str]:
                replies = session.liveliness().get(k.any_alive(), timeout=2.0)
                return {str(r.ok.key_expr).rsplit("/", 1)[-1] for r in replies if r.ok}

            # Both shards up and linked to this session (its subscribers declared on those
            # links before the tokens below): only then pose as the learner and the evaluator,
            # whose tokens start the schedule, so no sub-task event is sent before we listen.
            end = time.monotonic() + 120  # a safety net, not a measure: it fails a hang
            while not {"simulator", "simulator-1"} <= alive() and time.monotonic() < end:
                assert all(p.poll() is None for p in procs), logs()
                time.sleep(0.1)
            assert {"simulator", "simulator-1"} <= alive(), logs()
            tokens = [session.liveliness().declare_token(k.alive(n))
                      for n in ("learner", "evaluator")]  # fmt: skip
            seen: dict[str, set[int]] = {}
            events: dict[str, list[tuple[str, int, int]]] = {}
            steps: dict[str, int] = {}
            done: set[str] = set()
            want = {"train", "train-1", "train-2"}
            end = time.monotonic() + 200

            def finished() -> bool:
                # Events and frames travel on different keys, in no order relative to each
                # other: wait for both the last event and the last frame of every env.
                return done == want and all(steps.get(e) == 6 for e in want)

            while not finished() and time.monotonic() < end:
                try:
                    kind, payload = inbox.get(timeout=0.5)
                except queue.Empty:
                    continue
                if kind == "event":
                    e = decode(payload, SubtaskEvent)
                    events.setdefault(e.env, []).append((e.kind, e.index, e.steps))
                    if e.kind == "schedule_done":
                        done.add(e.env)
                    continue
                f = decode(payload, Frame)
                if f.seq in seen.setdefault(f.env, set()):
                    continue  # a re-sent frame
                seen[f.env].add(f.seq)
                steps[f.env] = max(steps.get(f.env, 0), f.step)
                if not (f.terminated or f.truncated):
                    session.put(k.cmd(f.env), encode(Command.of(f.env, f.seq, 1, 0)))
            assert done == want, (events, logs())
            for env in want:
                assert events[env] == [
                    ("start", 0, 2), ("end", 0, 2), ("start", 1, 2), ("end", 1, 2),
                    ("start", 2, 2), ("end", 2, 2), ("schedule_done", 2, 2),
                ], env  # fmt: skip
                assert steps[env] == 6, env

            def control(op: str, env: str) -> list[EnvControlReply]:
                request = EnvControl(op=op, env=env, track="straight", overrides={}, seed=1)
                # every queryable asked, every reply kept: a second one would show here
                replies = session.get(k.control(), payload=encode(request), timeout=5.0,
                                      target=zenoh.QueryTarget.ALL,
                                      consolidation=zenoh.ConsolidationMode.NONE)  # fmt: skip
                return [decode(r.ok.payload.to_bytes(), EnvControlReply) for r in replies if r.ok]

            # one answer, from shard 0 alone
            opened = control("open", "eval-0")
            assert len(opened) == 1 and opened[0].ok, (opened, logs())
            replay = control("replay", "train")
            assert len(replay) == 1, (replay, logs())
            assert not replay[0].ok and replay[0].error == "replay needs train_envs = 1"
            session.put(k.eval_done(), encode(RunDone(ok=True, reason="test", results_path="")))
            for p in procs:
                assert p.wait(timeout=60) == 0, logs()
            for t in tokens:
                t.undeclare()
            for s in subs:
                s.undeclare()
    finally:
        for p in procs:
            if p.poll() is None:
                p.kill()
                p.wait()
    stats = {n: json.loads((run_dir / "stats" / f"{n}.json").read_text())
             for n in ("simulator", "simulator-1")}  # fmt: skip
    assert stats["simulator"]["train_envs"] == ["train", "train-2"]
    assert stats["simulator-1"]["train_envs"] == ["train-1"]
    # the one refusal: the replay asked above, counted as every refused control request is
    assert stats["simulator"]["rejected"] == {"control_refused": 1}, stats
    assert stats["simulator-1"]["rejected"] == {}, stats
    assert not (run_dir / "state").exists()  # no checkpoints, no action log
