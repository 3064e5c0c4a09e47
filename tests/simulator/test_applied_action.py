"""Every stepped frame names the action the simulator applied (``Frame.applied_action``): the
commanded one in lockstep, the fresh or the held one on the realtime clock's tick."""

from __future__ import annotations

import logging

import numpy as np

from protocol.codec import decode, encode
from protocol.keys import Keys
from protocol.messages import Command, Frame, Message
from services.simulator.core import TRAIN, SimulatorCore
from services.simulator.runner import EnvRunner, Phase
from services.simulator.settings import resolve
from services.simulator.world import named_world


def test_runner_frames_carry_the_applied_action() -> None:
    world = named_world("default")
    runner = EnvRunner(TRAIN, [Phase("straight", world, 40), Phase("zero", world, 40)], 5,
                       announce=True)  # fmt: skip
    frames = [m for m in runner.start() if isinstance(m, Frame)]
    rng = np.random.default_rng(2)
    applied: dict[int, int] = {}  # seq of the frame a step produced -> the action applied
    while not runner.done:
        action = int(rng.integers(0, 9))
        out = [m for m in runner.apply(action) if isinstance(m, Frame)]
        applied[out[0].seq] = action
        frames += out
    assert len(applied) == 80
    seen_reset_after_a_step = False
    for f in frames:
        back = decode(encode(f), Frame)  # survives the wire
        if f.first:
            assert back.applied_action is None
            seen_reset_after_a_step |= f.seq > 0
        else:
            assert back.applied_action == applied[f.seq]
    assert seen_reset_after_a_step  # reset frames (after a final or a sub-task's end) too
    assert any(f.subtask_end and f.applied_action is not None for f in frames)


def core(realtime: bool) -> tuple[SimulatorCore, list[Message]]:
    """A core with its training env open on one long sub-task, and what it published."""
    schedule = [{"track": "straight", "steps": 1000}]
    settings = resolve({"experiment": {"seed": 3, "realtime": realtime, "schedule": schedule}})
    sent: list[Message] = []
    sim = SimulatorCore(Keys("applied"), settings, None, logging.getLogger("test.applied"),
                        sent.append, wait_for=())  # fmt: skip
    sim.on_alive("learner", True)
    assert TRAIN in sim.envs
    return sim, sent


def frames(sent: list[Message]) -> list[Frame]:
    return [decode(encode(m), Frame) for m in sent if isinstance(m, Frame)]  # as the wire gives


def test_lockstep_step_applies_and_reports_the_commanded_action() -> None:
    sim, sent = core(realtime=False)
    runner = sim.envs[TRAIN]
    for action in (2, 5, 7, 1):
        assert runner.pending is not None
        sim.on_command(TRAIN, Command.of(TRAIN, runner.pending.seq, action, 0))
        assert frames(sent)[-1].applied_action == action


def test_realtime_tick_reports_the_held_action_when_no_command_came() -> None:
    sim, sent = core(realtime=True)
    runner = sim.envs[TRAIN]

    def command(action: int) -> None:
        assert runner.pending is not None
        sim.on_command(TRAIN, Command.of(TRAIN, runner.pending.seq, action, 0))

    sim.tick()  # nothing commanded yet: the initial hold, action 0
    command(5)
    sim.tick()  # fresh
    sim.tick()  # late: 5 holds
    command(7)
    sim.tick()  # fresh
    sim.on_command(TRAIN, Command.of(TRAIN, 0, 2, 0))  # answers a frame long stepped past
    sim.tick()  # stale command ignored: 7 holds
    got = [f.applied_action for f in frames(sent) if not f.first]
    assert got[:5] == [0, 5, 5, 7, 7]
    assert (sim.missed, sim.late) == (3, 1)
