"""A sub-task that mixes settings (``mix``, ``mix_period``): the env switches world round robin
every ``mix_period`` steps, each switch a new episode on the same track; the checks refuse a bad
mix naming the entry; a checkpoint taken mid-mix continues bit for bit."""

from __future__ import annotations

import logging
from typing import Any

import numpy as np
import pytest

from protocol.actions import ACTIONS
from protocol.codec import encode
from protocol.keys import Keys
from protocol.messages import EnvControl, Frame, Message, SubtaskEvent
from services.common.config_file import ConfigError
from services.common.schedule import parse_schedule
from services.simulator.checkpoint import dump_runner, load_runner
from services.simulator.control import Refused, check_open
from services.simulator.core import SimulatorCore
from services.simulator.runner import EnvRunner, Phase
from services.simulator.schedule import normalise, validate
from services.simulator.settings import resolve
from services.simulator.sim import Simulation
from services.simulator.world import MAX_MIX, apply_overrides, named_world
from tests.simulator.helpers import proportional

IDEAL = named_world("ideal")
SCENE_MIX = {"mix": [{}, {"scene": "inverted"}, {"scene": "blue_grey"}], "mix_period": 4}


def frames(messages: list[Message]) -> list[Frame]:
    return [m for m in messages if isinstance(m, Frame)]


def drive(runner: EnvRunner, steps: int, controller: Any = None) -> list[Message]:
    """``runner`` started and stepped ``steps`` times (or until done): every message, in order.

    :param controller: pending frame -> action (default: the proportional controller on d)
    """
    out = runner.start()
    for _ in range(steps):
        if runner.done:
            break
        assert runner.pending is not None
        if controller is None:
            action = proportional(runner.pending.deviation)
        else:
            action = controller(runner.pending)
        out += runner.apply(action)
    return out


def scene_seen(frame: Frame, track: str, scenes: list[str]) -> str:
    """The scene whose camera image at the frame's pose is the frame's image (ideal world: no
    camera noise, so the image follows from the pose and the scene)."""
    seen = []
    for scene in scenes:
        sim = Simulation(track, apply_overrides(IDEAL, {"scene": scene}), 0)
        if np.array_equal(sim.place(*frame.pose).image, frame.image):
            seen.append(scene)
    assert len(seen) == 1, seen
    return seen[0]


def test_the_world_switches_every_period_steps_each_switch_a_new_episode() -> None:
    phase = Phase.of("zero", IDEAL, 23, SCENE_MIX)
    runner = EnvRunner("train", [phase], 3, announce=True)
    out = drive(runner, 23)
    got = frames(out)
    scenes = ["default", "inverted", "blue_grey"]
    for f in got:
        # A step's frame shows the entry that ran the step; a reset frame the one that starts.
        entry = (f.step // 4 if f.first else (f.step - 1) // 4) % 3
        assert scene_seen(f, "zero", scenes) == scenes[entry], f.step
    # Episodes end exactly at the switches (cut short, not failed) and at the phase's end.
    assert not any(f.terminated for f in got)
    assert [f.step for f in got if f.truncated] == [4, 8, 12, 16, 20, 23]
    firsts = [f for f in got if f.first]
    assert [(f.step, f.episode, f.episode_step) for f in firsts] == [
        (s, i, 0) for i, s in enumerate((0, 4, 8, 12, 16, 20))
    ]
    # Each new episode starts at the track's start, at rest.
    assert len({f.pose for f in firsts}) == 1
    # The step accounting of one phase: consecutive seqs, the phase's end only once, at its end.
    assert [f.seq for f in got] == list(range(len(got)))
    assert [f.step for f in got if f.subtask_end] == [23]
    assert (runner.step_count, runner.phase_steps, runner.episode) == (23, 23, 5)
    events = [m.kind for m in out if isinstance(m, SubtaskEvent)]
    assert events == ["start", "end", "schedule_done"]


def test_crossed_wheels_in_a_mix_turn_the_other_way() -> None:
    left_turn = next(i for i, (vl, vr) in enumerate(ACTIONS) if 0 <= vl < vr)
    phase = Phase.of("straight", IDEAL, 30, {"mix": [{}, {"crossed_wheels": True}],
                                             "mix_period": 5})  # fmt: skip
    runner = EnvRunner("train", [phase], 1)
    runner.start()
    turns = []
    while not runner.done:
        assert runner.pending is not None
        before = runner.pending.pose[2]
        step = frames(runner.apply(left_turn))[0]
        turns.append(np.sign(step.pose[2] - before))
    # Five steps turning left, five turning right (the wheels crossed), and so on.
    assert turns == [1] * 5 + [-1] * 5 + [1] * 5 + [-1] * 5 + [1] * 5 + [-1] * 5


def test_a_phase_without_a_mix_is_the_plain_phase() -> None:
    world = named_world("default")
    built = Phase.of("zero", world, 40, {"scene": "inverted"})
    assert built == Phase("zero", apply_overrides(world, {"scene": "inverted"}), 40,
                          {"scene": "inverted"})  # fmt: skip
    assert (built.mix, built.mix_period) == ((), 0)
    assert set(built.to_data()) == {"track", "world", "steps", "overrides"}
    assert Phase.from_data(built.to_data()) == built
    # One episode through the phase: nothing switches.
    got = frames(drive(EnvRunner("train", [Phase.of("zero", IDEAL, 40, {})], 5), 40))
    assert [f.step for f in got if f.truncated or f.first] == [0, 40]


def mixed_runner() -> EnvRunner:
    # Entries that differ in latency too: the restored simulation must be the current entry's.
    mixed = Phase.of("zero", named_world("default"), 47, {
        "camera_noise": 4.0,
        "mix": [{}, {"scene": "inverted", "latency_steps": 3}, {"crossed_wheels": True}],
        "mix_period": 6,
    })  # fmt: skip
    return EnvRunner("train", [mixed, Phase.of("zero", named_world("default"), 20, {})], 9,
                     announce=True)  # fmt: skip


@pytest.mark.parametrize("cut", [0, 3, 6, 11, 12, 13, 30, 47, 50, 67])
def test_a_checkpoint_mid_mix_continues_bit_for_bit(cut: int) -> None:
    actions = np.random.default_rng(2).integers(0, 9, size=67).tolist()
    whole = mixed_runner()
    uninterrupted = [encode(m) for m in whole.start()]
    for action in actions:
        uninterrupted += [encode(m) for m in whole.apply(action)]
    assert whole.done

    first = mixed_runner()
    resumed = [encode(m) for m in first.start()]
    for action in actions[:cut]:
        resumed += [encode(m) for m in first.apply(action)]
    again = load_runner(dump_runner(first), "test checkpoint")
    assert again.phases == first.phases
    for action in actions[cut:]:
        resumed += [encode(m) for m in again.apply(action)]
    assert resumed == uninterrupted


def test_a_mixed_run_repeats_and_its_seed_matters() -> None:
    def run(seed: int) -> list[bytes]:
        phase = Phase.of("zero", named_world("default"), 30, SCENE_MIX)
        return [encode(m) for m in drive(EnvRunner("train", [phase], seed), 30)]

    assert run(4) == run(4)
    assert run(4) != run(5)


# -- checks ------------------------------------------------------------------------------------


def sub(overrides: dict[str, Any]) -> list[dict[str, Any]]:
    return [{"track": "zero", "steps": 10, "overrides": overrides}]


@pytest.mark.parametrize(
    ("overrides", "says"),
    [
        ({"mix": [{}, {"scene": "neon"}], "mix_period": 5}, r"mix\[1\]: .*unknown scene 'neon'"),
        ({"mix": [{"fog": 1}, {}], "mix_period": 5}, r"mix\[0\]: unknown world override.*'fog'"),
        ({"mix": [{}, {"latency_steps": -1}], "mix_period": 5}, r"mix\[1\]: .*'latency_steps'"),
        ({"mix": [{}, {"motor_gains": [1]}], "mix_period": 5}, r"mix\[1\]: .*'motor_gains'"),
        ({"scene": "neon", "mix": [{}, {}], "mix_period": 5}, r"unknown scene 'neon'"),
        ({"mix": [{}, {}]}, r"'mix': needs 'mix_period'"),
        ({"mix_period": 3}, r"'mix_period': given without 'mix'"),
        ({"mix": [{}], "mix_period": 3}, r"'mix': expected a list of 2..16"),
        ({"mix": [{}] * (MAX_MIX + 1), "mix_period": 3}, r"'mix': expected a list of 2..16"),
        ({"mix": "inverted", "mix_period": 3}, r"'mix': expected a list"),
        ({"mix": [{}, 3], "mix_period": 3}, r"'mix\[1\]': expected a mapping"),
        ({"mix": [{}, {"mix": [{}, {}], "mix_period": 1}], "mix_period": 2},
         r"'mix\[1\]': 'mix' cannot be nested"),
        ({"mix": [{}, {"mix_period": 1}], "mix_period": 2}, r"'mix\[1\]': 'mix_period' cannot"),
        ({"mix": [{}, {}], "mix_period": 0}, r"'mix_period': expected an integer in 1..10000"),
        ({"mix": [{}, {}], "mix_period": 10**9 + 1}, r"'mix_period': expected an integer"),
        ({"mix": [{}, {}], "mix_period": 2.5}, r"'mix_period': expected an integer"),
        ({"mix": [{}, {}], "mix_period": True}, r"'mix_period': expected an integer"),
    ],
)  # fmt: skip
def test_a_bad_mix_is_refused_naming_the_sub_task_and_the_entry(
    overrides: dict[str, Any], says: str
) -> None:
    schedule = parse_schedule(sub(overrides))  # the structure check takes them as data
    with pytest.raises(ValueError, match=rf"schedule 'custom' sub-task 0: .*{says}"):
        validate(schedule)


def test_a_bad_mix_in_a_config_file_is_refused_naming_the_table() -> None:
    bad = {"mix": [{}, {"scene": "neon"}], "mix_period": 5}
    doc = {"experiment": {"train_steps": 10}, "schedules": {"mixed": {"subtasks": sub(bad)}}}
    with pytest.raises(ConfigError, match=r"\[schedules.mixed\]: .*sub-task 0: mix\[1\]: .*neon"):
        resolve(doc)


def test_a_mix_is_normalised_keeping_its_shape() -> None:
    given = {"camera_noise": 4, "mix": [{}, {"motor_gains": [1, 0.5]}], "mix_period": 3}
    got = normalise(parse_schedule(sub(given))).subtasks[0].overrides
    assert got == {"camera_noise": 4.0, "mix": [{}, {"motor_gains": [1.0, 0.5]}], "mix_period": 3}
    assert list(got) == list(given) and type(got["mix"][1]["motor_gains"]) is list


def test_the_training_env_runs_the_mix_and_its_events_carry_it_as_given() -> None:
    overrides = {"camera_noise": 4.0, "mix": [{}, {"scene": "inverted"}], "mix_period": 3}
    settings = resolve({"experiment": {"seed": 2, "schedule": sub(overrides)}})
    sent: list[Message] = []
    core = SimulatorCore(Keys("mix"), settings, None, logging.getLogger("test"), sent.append)
    core.on_alive("learner", True)
    core.on_alive("evaluator", True)
    phase = core.envs["train"].phases[0]
    base = apply_overrides(named_world("default"), {"camera_noise": 4.0})
    assert phase.mix == (base, apply_overrides(base, {"scene": "inverted"}))
    assert phase.mix_period == 3
    start = next(m for m in sent if isinstance(m, SubtaskEvent))
    assert start.overrides == overrides


# -- evaluation envs ---------------------------------------------------------------------------

BASE = named_world("default")
TRACKS = {"zero", "straight"}


def test_an_evaluation_env_opened_on_a_mix_mixes_the_same_way() -> None:
    worlds, period = check_open("eval-r0-c1", "zero", SCENE_MIX, base=BASE, tracks=TRACKS,
                                open_envs=[])  # fmt: skip
    scenes = tuple(
        apply_overrides(BASE, {"scene": s}) for s in ("default", "inverted", "blue_grey")
    )
    assert (worlds, period) == (scenes, 4)
    settings = resolve({"experiment": {"train_steps": 5, "seed": 1}})
    core = SimulatorCore(Keys("mix"), settings, None, logging.getLogger("test"), lambda m: None)
    request = EnvControl(op="open", env="eval-r0-c1", track="zero", overrides=SCENE_MIX, seed=7)
    reply, first = core.on_control(request)
    assert reply.ok, reply.error
    runner = core.envs["eval-r0-c1"]
    assert runner.phases[0].mix == scenes
    got = frames(first)
    for _ in range(12):
        assert runner.pending is not None
        got += frames(runner.apply(proportional(runner.pending.deviation)))
    # The episodes end at each switch (an evaluation env has no phase end).
    assert [f.step for f in got if f.truncated] == [4, 8, 12]
    assert [f.step for f in got if f.first] == [0, 4, 8, 12]


@pytest.mark.parametrize(
    ("overrides", "says"),
    [
        ({"mix": [{}] * (MAX_MIX + 1), "mix_period": 3}, "2..16"),
        ({"mix": [{}, {"substeps": 10**9}], "mix_period": 3}, r"mix\[1\]: .*at most 100"),
        ({"latency_steps": 50, "mix": [{}, {}], "mix_period": 3}, "at most 20"),
        ({"mix": [{"gravity": 1}, {}], "mix_period": 3}, r"mix\[0\]: unknown world override"),
        ({"mix": [{}, {"mix": []}], "mix_period": 3}, "cannot be nested"),
        ({"mix": [{}, {}], "mix_period": 10**12}, "mix_period"),
        ({"mix": [{}, {}]}, "needs 'mix_period'"),
        ({"mix": [{}, ["scene"]], "mix_period": 3}, r"'mix\[1\]': expected a mapping"),
    ],
)
def test_a_bad_mix_in_a_request_is_refused(overrides: dict[str, Any], says: str) -> None:
    with pytest.raises(Refused, match=says):
        check_open("eval-0", "zero", overrides, base=BASE, tracks=TRACKS, open_envs=[])


def test_a_checkpoint_with_a_broken_mix_is_refused() -> None:
    data = mixed_runner().to_data()
    data["phases"][0]["mix"] = data["phases"][0]["mix"][:1]
    with pytest.raises(ValueError, match=r"phase\.mix"):
        EnvRunner.from_data(data)
    data = mixed_runner().to_data()
    data["phases"][0]["mix_period"] = 0
    with pytest.raises(ValueError, match=r"phase\.mix_period"):
        EnvRunner.from_data(data)
    data = mixed_runner().to_data()
    data["phases"][0]["mix"][0] = dict(data["phases"][0]["mix"][1])
    with pytest.raises(ValueError, match="the mix's first world"):
        EnvRunner.from_data(data)
