"""Every stepped frame names the action the simulator applied (``Frame.applied_action``): the
commanded one in lockstep, the fresh or the held one on the realtime clock's tick."""

from __future__ import annotations

import logging
from types import SimpleNamespace

import numpy as np

from protocol.codec import decode, encode
from protocol.keys import Keys
from protocol.messages import Command, Frame
from services.simulator.node import TRAIN, SimulatorNode
from services.simulator.runner import EnvRunner, Phase
from services.simulator.world import named_world


class Sink:
    def __init__(self) -> None:
        self.sent: list[bytes] = []

    def put(self, payload: bytes) -> None:
        self.sent.append(payload)

    def frames(self) -> list[Frame]:
        return [decode(p, Frame) for p in self.sent]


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


def node(realtime: bool) -> tuple[SimulatorNode, Sink]:
    settings = SimpleNamespace(realtime=realtime, checkpoint_every=10**9, schedule=())
    sim = SimulatorNode(None, Keys("applied"), settings, None, logging.getLogger("test.applied"),
                        wait_for=())  # type: ignore[arg-type]  # fmt: skip
    runner = EnvRunner(TRAIN, [Phase("straight", named_world("default"), 1000)], 3)
    sink = Sink()
    sim.envs[TRAIN] = runner
    sim.frame_pubs[TRAIN] = sink
    sim.event_pubs[TRAIN] = Sink()
    sim._publish(runner, runner.start())
    return sim, sink


def test_lockstep_step_applies_and_reports_the_commanded_action() -> None:
    sim, sink = node(realtime=False)
    for action in (2, 5, 7, 1):
        sim._step(sim.envs[TRAIN], action)
        assert sink.frames()[-1].applied_action == action


def test_realtime_tick_reports_the_held_action_when_no_command_came() -> None:
    sim, sink = node(realtime=True)
    runner = sim.envs[TRAIN]

    def command(action: int) -> None:
        assert runner.pending is not None
        sim.latest[TRAIN] = Command.of(TRAIN, runner.pending.seq, action, 0)

    sim._tick()  # nothing commanded yet: the initial hold, action 0
    command(5)
    sim._tick()  # fresh
    sim._tick()  # late: 5 holds
    command(7)
    sim._tick()  # fresh
    sim.latest[TRAIN] = Command.of(TRAIN, 0, 2, 0)  # answers a frame long stepped past
    sim._tick()  # stale command ignored: 7 holds
    got = [f.applied_action for f in sink.frames() if not f.first]
    assert got[:5] == [0, 5, 5, 7, 7]
    assert sim.missed == 3
