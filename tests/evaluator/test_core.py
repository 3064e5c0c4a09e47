"""The evaluator's core through its public API, with a stub simulator and learner: a whole run
to results.json, the retry after a refused env, the timing from an injected clock, the
training stream's order and the simulator going away."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path
from typing import Any

from protocol.messages import EnvControl, EvalResult, Frame, RunDone
from services.common import statefile
from services.evaluator.core import OPEN_RETRY_S
from services.evaluator.metrics import EPISODES_CSV_HEADER
from services.evaluator.settings import EvaluatorSettings, resolve
from services.evaluator.timing import timing_fields
from tests.evaluator.fakes import (
    FakeClock,
    Rig,
    StubSimulator,
    announce,
    feed_train_frame,
    subtask_event,
)
from tests.streams import frame_stream as train_stream

SEED = 3


def settings(
    *subtasks: tuple[str, int], eval_steps: int = 20, **evaluator: Any
) -> EvaluatorSettings:
    """A run of ``subtasks`` (track, steps) with the ``[evaluator]`` keys given."""
    doc = {
        "experiment": {"run_id": "core", "preset": "qtable", "seed": SEED,
                       "eval_steps": eval_steps, "schedule": "here"},
        "schedules": {"here": {"subtasks": [{"track": t, "steps": n} for t, n in subtasks]}},
        "evaluator": {"record": False, "curve_steps": 10, **evaluator},
    }  # fmt: skip
    return resolve(doc)


def train(rig: Rig, frames: list[Frame], announcements: dict[int, list[Any]]) -> None:
    """Feed the training stream with its sub-task events; after the frame of step s, the
    announcements ``announcements[s]``, then let the core run what it can (as the node's
    loop does between messages)."""
    core = rig.core
    facts = core.settings.schedule
    assert facts is not None
    started: set[int] = set()
    for frame in frames:
        feed_train_frame(core, frame, started)
        if not frame.first:
            for ann in announcements.pop(frame.step, []):
                rig.serve(ann)
        rig.run_evaluations()
    core.on_subtask_event(subtask_event(facts, "schedule_done"))


def test_a_run_from_the_stream_and_the_announcements_to_results_json(tmp_path: Path) -> None:
    rig = Rig(settings(("straight", 30), ("zero", 30)), tmp_path, frame_time=0.01)
    core = rig.core
    assert core.start() is False
    rig.serve(announce(0, 0, -1, "initial"))
    frames = train_stream(SEED, (30, 30))
    train(rig, frames, {10: [announce(1, 10, 0, "periodic")],
                        30: [announce(2, 30, 0, "subtask_end")],
                        60: [announce(3, 60, 1, "subtask_end")]})  # fmt: skip
    rig.run_evaluations()
    assert core.finished and core.job is None

    path = core.finish()
    core.close()
    assert path == str(tmp_path / "results.json")
    results = json.loads(Path(path).read_text())
    assert results["schema"] == "trackshift.results/3" and results["seed"] == SEED
    subs = results["subtasks"]
    assert [s["track"] for s in subs] == ["straight", "zero"]
    assert [s["history"]["steps"] for s in subs] == [30, 30]
    assert [s["last_policy"]["policy_version"] for s in subs] == [2, 3]
    assert [s["last_policy"]["eval_steps"] for s in subs] == [20, 20]
    matrix = results["matrix"]
    assert [r["policy_version"] for r in matrix["rows"]] == [0, 2, 3]
    assert all(v is not None for row in matrix["reward_per_step"] for v in row)
    assert results["transfer"] is not None
    assert [(p["step"], p["subtask"], p["policy_version"], p["steps"])
            for p in results["learning_curve"]] == [(10, 0, 1, 10)]  # fmt: skip
    assert results["timing"]["train_steps"] == 60
    assert results["timing"]["eval_steps"] == 6 * 20 + 10
    assert results["rejected"] == {"evaluator": {}}

    # Every cell on its own env, the same world seed down a column, each env closed after.
    opened = rig.sim.opened()
    envs = {r.env: r.seed for r in opened}
    assert envs == {"eval-v1": SEED * 1009, **{f"eval-r{r}-c{c}": SEED * 1009 + c
                                               for r in range(3) for c in range(2)}}  # fmt: skip
    assert len(opened) == 7
    closed = [r.env for r in rig.sim.requests if r.op == "close"]
    assert sorted(closed) == sorted(envs)
    assert sorted((tmp_path / "traces").iterdir()) == sorted(
        tmp_path / "traces" / f"r{r}-s{c}.json" for r in range(3) for c in range(2)
    )

    # Each sub-task's own policy published as it finished, the end last.
    published = rig.of_type(EvalResult)
    assert [(e.subtask, e.policy_version) for e in published] == [(0, 2), (1, 3)]
    assert [e.sum_reward for e in published] == [s["last_policy"]["sum_reward"] for s in subs]
    assert rig.emitted[-1] == RunDone(ok=True, reason="complete", results_path=path)

    lines = (tmp_path / "episodes.csv").read_text().splitlines()
    assert lines[0] == EPISODES_CSV_HEADER
    assert len(lines) - 1 == len(core.train_episodes.episodes) > 0
    stats = json.loads((tmp_path / "stats" / "evaluator.json").read_text())
    assert stats["rejected"] == {} and stats["eval_steps"] == 130
    assert (tmp_path / statefile.EVALUATOR_FILE).is_file()


def test_a_run_without_a_run_directory_only_publishes() -> None:
    rig = Rig(settings(("straight", 12), curve_steps=0, matrix=False))
    rig.core.start()
    rig.serve(announce(0, 0, -1, "initial"))
    train(rig, train_stream(SEED, (12,)), {12: [announce(1, 12, 0, "subtask_end")]})
    rig.run_evaluations()
    assert rig.core.finished
    assert rig.core.finish() == ""
    assert rig.emitted[-1] == RunDone(ok=True, reason="complete", results_path="")
    assert [r.env for r in rig.sim.opened()] == ["eval-r1-c0"]


def ready(rig: Rig) -> None:
    """A one-sub-task run whose own cell can start (matrix off, no curve)."""
    facts = rig.core.settings.schedule
    assert facts is not None
    rig.core.on_subtask_event(subtask_event(facts, "start", 0))
    rig.serve(announce(0, 0, -1, "initial"))
    rig.serve(announce(1, 12, 0, "subtask_end"))


def test_a_refused_env_is_asked_for_again_not_before_half_a_second() -> None:
    clock = FakeClock(10.0)
    rig = Rig(settings(("straight", 12), curve_steps=0, matrix=False), clock=clock,
              sim=StubSimulator(refuse=1))  # fmt: skip
    ready(rig)
    assert rig.core.start_next() == 10.0 + OPEN_RETRY_S  # refused: no job, a time to wait for
    assert rig.core.job is None and rig.core.retry_at == 10.0 + OPEN_RETRY_S
    clock.advance(0.3)
    assert rig.core.start_next() == 10.0 + OPEN_RETRY_S  # too soon: not asked
    assert len(rig.sim.opened()) == 1
    clock.advance(0.2)
    assert rig.core.start_next() is None  # now it is, and granted
    assert rig.core.job is not None and rig.core.retry_at is None
    first, again = rig.sim.opened()
    assert first == again and first.env == "eval-r1-c0"
    rig.pump()
    assert rig.core.job is None and (1, 0) in rig.core.plan.done


def test_no_answer_from_the_simulator_waits_the_same() -> None:
    clock = FakeClock(0.0)
    rig = Rig(settings(("straight", 12), curve_steps=0, matrix=False), clock=clock)
    ready(rig)
    rig.peers.sim = None  # nobody answers
    assert rig.core.start_next() == OPEN_RETRY_S and rig.core.job is None
    rig.peers.sim = rig.sim
    clock.advance(OPEN_RETRY_S)
    assert rig.core.start_next() is None and rig.core.job is not None


def test_the_timing_comes_from_the_injected_clock(tmp_path: Path) -> None:
    clock = FakeClock(50.0)
    rig = Rig(settings(("straight", 10), curve_steps=0, matrix=False, eval_steps=5), tmp_path,
              clock=clock)  # fmt: skip
    core = rig.core
    core.start()
    facts = core.settings.schedule
    assert facts is not None
    core.on_subtask_event(subtask_event(facts, "start", 0))
    frames = train_stream(SEED, (10,))
    core.on_frame("train", frames[0])  # the first training frame: training time starts
    clock.advance(2.0)
    for frame in frames[1:]:
        core.on_frame("train", frame)
    core.on_subtask_event(subtask_event(facts, "end", 0))
    clock.advance(3.0)
    core.on_subtask_event(subtask_event(facts, "schedule_done"))  # and ends: 5 s
    rig.serve(announce(0, 0, -1, "initial"))
    rig.serve(announce(1, 10, 0, "subtask_end"))
    clock.advance(100.0)  # time after the schedule's end is not training time
    assert core.start_next() is None  # the env opens at 155
    clock.advance(4.0)
    rig.pump()  # and the evaluation ends at 159
    assert core.finished
    assert core.timing() == {
        "train_steps": 10,
        "train_wall_s": 5.0,
        "train_steps_per_s": 2.0,
        "train_steps_timed": 10,
        "eval_steps": 5,
        "eval_wall_s": 4.0,
        "eval_steps_per_s": 5 / 4.0,
    }
    assert json.loads(Path(core.finish()).read_text())["timing"] == core.timing()


def test_a_resumed_run_counts_the_training_time_of_both_invocations(tmp_path: Path) -> None:
    run = settings(("straight", 20), curve_steps=0, matrix=False)
    frames = train_stream(SEED, (20,))
    clock = FakeClock(10.0)
    a = Rig(run, tmp_path, clock=clock)
    a.core.start()
    for frame in frames[:5]:
        a.core.on_frame("train", frame)
    clock.advance(3.0)
    a.core.checkpoint()  # then it stops

    clock = FakeClock(1000.0)  # it stood stopped: not counted
    b = Rig(run, tmp_path, clock=clock)
    assert b.core.start() and b.core.train_wall_prior_s == 3.0
    for frame in frames[5:]:
        b.core.on_frame("train", frame)
    clock.advance(2.0)
    facts = run.schedule
    assert facts is not None
    b.core.on_subtask_event(subtask_event(facts, "schedule_done"))
    timing = b.core.timing()
    assert timing["train_wall_s"] == 5.0 and timing["train_steps"] == 20
    assert timing["train_steps_per_s"] == 4.0


def test_more_training_envs_add_the_env_rate() -> None:
    timing = timing_fields(train_steps=30, untimed_train_steps=10, train_wall_s=4.0,
                           eval_steps=0, eval_wall_s=0.0, train_envs=3)  # fmt: skip
    assert timing["train_steps_per_s"] == 5.0 and timing["train_steps_timed"] == 20
    assert timing["eval_steps_per_s"] == 0.0
    assert timing["train_envs"] == 3 and timing["env_steps_per_s"] == 15.0


def test_training_frames_are_taken_in_seq_order_and_a_gap_asks_for_a_replay() -> None:
    rig = Rig(settings(("straight", 30)))
    core = rig.core
    frames = train_stream(SEED, (30,))
    core.on_frame("train", frames[3])  # ahead: dropped, the journal asked for from seq 0
    assert core.train_last_seq == -1
    assert rig.sim.requests == [EnvControl(op="replay", env="train", track="", overrides={},
                                           seed=0, from_seq=0)]  # fmt: skip
    core.on_frame("train", frames[0], b"a")
    core.on_frame("train", frames[0], b"a")  # a re-send: dropped
    core.on_frame("train", frames[0], b"b")  # the same seq with other bytes: forged
    core.on_frame("eval-r0-c0", frames[1])  # a frame naming another env than its key's
    core.on_frame("eval-r0-c0", dataclasses.replace(frames[1], env="eval-r0-c0"))  # no such job
    assert core.train_last_seq == 0 and core.train_steps == 0
    assert core.rejects.as_dict() == {"conflicting_duplicate": 1, "env_mismatch": 1}
    core.idle()  # no gap now: nothing asked
    assert len(rig.sim.requests) == 1


def test_a_replay_the_simulator_cannot_serve_goes_on_at_the_next_frame() -> None:
    rig = Rig(settings(("straight", 30)), sim=StubSimulator(replay_ok=False))
    core = rig.core
    frames = [f for f in train_stream(SEED, (30,)) if not f.final]
    core.on_frame("train", frames[4])  # asks, is refused: the next frame ahead is taken
    assert core.train_last_seq == -1
    core.on_frame("train", frames[5])
    assert core.train_last_seq == frames[5].seq and core.train_order.resynced == 1


def test_the_simulator_going_away_puts_the_evaluation_back() -> None:
    rig = Rig(settings(("straight", 12), curve_steps=0, matrix=False))
    ready(rig)
    core = rig.core
    core.start_next()
    rig.pump(limit=3)
    core.on_alive("learner", False)  # not the simulator: nothing happens
    assert core.job is not None
    core.on_alive("simulator", False)
    assert core.job is None and core.plan.started == set()
    rig.sim.pending.clear()  # its env went with it
    core.on_alive("simulator", True)
    core.start_next()
    rig.pump()
    assert [r.env for r in rig.sim.opened()] == ["eval-r1-c0", "eval-r1-c0"]
    assert core.plan.done[(1, 0)].steps == 20 and core.eval_steps_done == 20
