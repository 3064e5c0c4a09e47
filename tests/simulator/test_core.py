"""The simulator's core driven directly, one call at a time, what it publishes collected: the
schedule's start, lockstep steps and stale commands, the realtime clock's hold, the crash
recovery's one replay, and the run's end."""

from __future__ import annotations

import logging
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from protocol.codec import encode
from protocol.keys import Keys
from protocol.messages import Command, EnvControl, Frame, Message, RunDone, SubtaskEvent
from services.simulator.core import TRAIN, SimulatorCore
from services.simulator.settings import SimSettings, resolve, with_shard

LOG = logging.getLogger("test.core")
DONE = RunDone(ok=True, reason="complete", results_path="")
# Three sub-tasks on the track whose floor renders fastest (a sub-task's world differs by its
# overrides only).
SCHEDULE = [
    {"track": "zero", "steps": 12},
    {"track": "zero", "steps": 12, "overrides": {"scene": "inverted"}},
    {"track": "zero", "steps": 12, "overrides": {"latency_steps": 2}},
]


def settings_of(**experiment: Any) -> SimSettings:
    doc = {"run_id": "core", "seed": 4, "schedule": SCHEDULE, **experiment}
    return resolve({"experiment": doc})


def make(
    run_dir: Path | None = None, clock: Callable[[], float] | None = None, **experiment: Any
) -> tuple[SimulatorCore, list[Message]]:
    sent: list[Message] = []
    core = SimulatorCore(Keys("core"), settings_of(**experiment), run_dir, LOG, sent.append,
                         clock=clock or time.perf_counter)  # fmt: skip
    return core, sent


def start(core: SimulatorCore) -> None:
    core.on_alive("learner", True)
    core.on_alive("evaluator", True)
    assert core.started


def answer(core: SimulatorCore, action: int, env: str = TRAIN) -> None:
    """The command for ``env``'s pending frame."""
    pending = core.envs[env].pending
    assert pending is not None
    core.on_command(env, Command.of(env, pending.seq, action, 0))


def wire(messages: Sequence[Message]) -> list[bytes]:
    return [encode(m) for m in messages]


def test_the_schedule_starts_once_the_learner_and_the_evaluator_are_present() -> None:
    core, sent = make()
    core.on_alive("learner", True)
    core.on_alive("evaluator", True)
    core.on_alive("evaluator", False)
    # started once both were present; a later absence does not undo it, nor start it again
    assert core.started and sorted(core.envs) == [TRAIN]
    core.on_alive("evaluator", True)
    kinds = [m.kind if isinstance(m, SubtaskEvent) else "frame" for m in sent]
    assert kinds == ["start", "frame"]

    late, nothing = make()
    late.on_alive("learner", True)
    late.on_alive("learner", False)
    late.on_alive("evaluator", True)
    assert not late.started and nothing == [] and late.envs == {}


def test_lockstep_steps_on_the_pending_frames_command_and_counts_the_others_stale() -> None:
    core, sent = make()
    start(core)
    runner = core.envs[TRAIN]
    first = runner.pending
    assert first is not None
    sent.clear()
    core.on_command(TRAIN, Command.of(TRAIN, first.seq, 6, 0))
    (frame,) = sent
    assert isinstance(frame, Frame)
    assert (frame.seq, frame.step, frame.applied_action) == (first.seq + 1, 1, 6)
    # the same command again, one for a frame not yet made, one for the first frame: stale
    for seq in (first.seq, first.seq + 5, 0):
        core.on_command(TRAIN, Command.of(TRAIN, seq, 2, 0))
    assert core.stale == 3 and len(sent) == 1 and runner.step_count == 1
    # a command naming another env than its key's, and one for no open env: rejected
    core.on_command(TRAIN, Command.of("eval-0", frame.seq, 2, 0))
    core.on_command("eval-3", Command.of("eval-3", 0, 2, 0))
    assert core.rejects.as_dict() == {"env_mismatch": 1, "unknown_env": 1}
    assert len(sent) == 1 and core.stats() == {"stale_commands": 3}
    # the resend timer publishes the pending frame again, unchanged
    core.resend_pending()
    assert wire(sent[1:]) == [encode(frame)]


def test_a_lockstep_run_is_the_bare_runners_bit_for_bit() -> None:
    core, sent = make()
    start(core)
    bare = core.train_runner()
    expected = bare.start()
    rng = np.random.default_rng(7)
    while not core.envs[TRAIN].done:
        action = int(rng.integers(0, 9))
        answer(core, action)
        expected += bare.apply(action)
    assert wire(sent) == wire(expected)
    assert isinstance(sent[-1], SubtaskEvent) and sent[-1].kind == "schedule_done"


def test_the_realtime_clock_holds_the_previous_action_when_no_command_came() -> None:
    times = iter([10.0, 10.25, 10.4, 10.6, 10.85])
    core, sent = make(clock=lambda: next(times), realtime=True)
    start(core)
    runner = core.envs[TRAIN]

    def applied() -> int | None:
        frames = [m for m in sent if isinstance(m, Frame)]
        return frames[-1].applied_action

    core.tick(10.0)  # no command yet: 0 held, missed
    assert (applied(), core.missed) == (0, 1)
    answer(core, 3)
    assert runner.step_count == 1  # kept for the tick, not stepped
    core.tick(10.2)  # fresh
    assert (applied(), core.missed) == (3, 1)
    core.tick(10.4)  # none: 3 holds
    assert (applied(), core.missed) == (3, 2)
    stale = Command.of(TRAIN, 0, 8, 0)  # answers a frame stepped past
    core.on_command(TRAIN, stale)
    assert core.late == 1
    core.tick(10.6)  # the late one is not applied: 3 holds
    assert (applied(), core.missed) == (3, 3)
    answer(core, 5)
    answer(core, 7)  # the latest command for the frame wins
    core.tick(10.8)
    assert (applied(), core.missed, core.late) == (7, 3, 1)
    assert runner.step_count == 5 and core.stale == 0
    # the tick figures come from the injected clock and the deadlines given
    stats = core.stats()["realtime"]
    assert stats["ticks"] == 5 and stats["rate_hz"] == pytest.approx(4 / 0.85)
    assert stats["lateness_p50_s"] == pytest.approx(0.0)
    assert stats["lateness_p99_s"] == pytest.approx(0.05)  # 0.05 late twice, on time thrice
    assert (stats["missed_commands"], stats["late_commands"]) == (3, 1)


def run_with_state(run_dir: Path, steps: int, seed: int = 5) -> tuple[SimulatorCore, list[Message]]:
    """A lockstep run of ``steps`` commanded steps, checkpointed every 5 steps."""
    core, sent = make(run_dir, checkpoint_every=5)
    core.prepare()
    start(core)
    rng = np.random.default_rng(seed)
    for _ in range(steps):
        answer(core, int(rng.integers(0, 9)))
    return core, sent


def replay(core: SimulatorCore, from_seq: int) -> Sequence[Message]:
    reply, after = core.on_control(EnvControl(op="replay", env=TRAIN, track="", overrides={},
                                              seed=0, from_seq=from_seq))  # fmt: skip
    assert reply.ok, reply
    return after


def test_a_resume_and_a_replay_request_give_the_same_frames(tmp_path: Path) -> None:
    live, published = run_with_state(tmp_path, 17)
    assert live.envs[TRAIN].step_count == 17

    # a simulator restarted on the run directory resumes from the step-15 checkpoint
    resumed, resent = make(tmp_path, checkpoint_every=5)
    resumed.prepare()
    start(resumed)
    assert resumed.resumed_from == 15
    first = resent[0]
    assert isinstance(first, Frame) and first.step == 15
    # what it publishes again is what was published from that frame on ...
    at = next(i for i, m in enumerate(published) if isinstance(m, Frame) and m.seq == first.seq)
    assert wire(resent) == wire(published[at:])
    # ... and what a replay request from that frame gives, from either simulator
    assert wire(replay(live, first.seq)) == wire(resent)
    assert wire(replay(resumed, first.seq)) == wire(resent)
    # a replay from the start regenerates every message after the first sub-task's start
    # event (the step-0 checkpoint is taken just after it)
    assert isinstance(published[0], SubtaskEvent) and published[0].kind == "start"
    assert wire(replay(resumed, 0)) == wire(published[1:])
    # and the resumed env goes on exactly as the live one does
    for action in (1, 4, 8):
        live_before, resumed_before = len(published), len(resent)
        answer(live, action)
        answer(resumed, action)
        assert wire(resent[resumed_before:]) == wire(published[live_before:])


def test_a_replay_of_nothing_missing_publishes_nothing(tmp_path: Path) -> None:
    live, _ = run_with_state(tmp_path, 3)
    pending = live.envs[TRAIN].pending
    assert pending is not None
    assert replay(live, pending.seq + 1) == []


def test_run_done_is_refused_until_the_schedule_has_ended() -> None:
    core, _ = make()
    core.on_done(DONE)  # not started
    start(core)
    core.on_done(DONE)  # started, not done
    assert not core.done and core.rejects.as_dict() == {"premature_done": 2}
    while not core.envs[TRAIN].done:
        answer(core, 0)
    core.on_done(DONE)
    assert core.done and core.rejects.as_dict() == {"premature_done": 2}


def test_a_shard_believes_run_done_once_its_own_envs_are_done() -> None:
    settings = with_shard(settings_of(train_envs=2, sim_processes=2), 1)
    sent: list[Message] = []
    core = SimulatorCore(Keys("core"), settings, None, LOG, sent.append)
    core.on_alive("learner", True)
    core.on_alive("evaluator", True)
    assert not core.started  # it awaits the other shard too
    core.on_alive("simulator", True)
    assert sorted(core.envs) == ["train-1"]
    core.on_done(DONE)
    assert not core.done
    while not core.envs["train-1"].done:
        answer(core, 0, env="train-1")
    core.on_done(DONE)
    assert core.done and core.rejects.as_dict() == {"premature_done": 1}
