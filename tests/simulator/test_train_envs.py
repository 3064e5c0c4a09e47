"""Several training envs (``[experiment].train_envs`` = N) over ``sim_processes`` = P simulator
processes: the settings split every sub-task's steps among the envs and refuse what cannot run,
shard k serves the envs i with i % P == k, env 0 is exactly a one-env run's env, and a run
with N > 1 keeps no recovery state. Pure: the simulator's core is driven without Zenoh, what it
publishes collected."""

from __future__ import annotations

import logging
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from protocol.codec import encode
from protocol.keys import Keys, train_env_id
from protocol.messages import (
    Command,
    ControlOp,
    EnvControl,
    EnvControlReply,
    Frame,
    Message,
    SubtaskEvent,
)
from services.common.config_file import ConfigError
from services.simulator.core import SimulatorCore
from services.simulator.runner import EnvRunner
from services.simulator.settings import SimSettings, resolve, with_shard

RUN = "train-envs"


def doc(**experiment: Any) -> dict[str, Any]:
    return {"experiment": {"run_id": RUN, "schedule": "paper", **experiment}}


def core(
    settings: SimSettings, run_dir: Path | None = None, sent: list[Message] | None = None
) -> SimulatorCore:
    """A core that awaits no learner nor evaluator (only the other shards, if any)."""
    sink: list[Message] = [] if sent is None else sent
    return SimulatorCore(Keys(RUN), settings, run_dir, logging.getLogger("test.envs"),
                         sink.append, wait_for=())  # fmt: skip


def start(sim: SimulatorCore) -> None:
    """Start the schedule as the node does: every awaited service present."""
    for service in sorted(sim.wait_for) or ["learner"]:
        sim.on_alive(service, True)
    assert sim.started


def step(sim: SimulatorCore, runner: EnvRunner, action: int) -> None:
    """A lockstep command answering the runner's pending frame."""
    assert runner.pending is not None
    sim.on_command(runner.env_id, Command.of(runner.env_id, runner.pending.seq, action, 0))


def first_frame(runner: EnvRunner) -> Frame:
    return next(m for m in runner.start() if isinstance(m, Frame))


# -- settings ---------------------------------------------------------------------------------
def test_defaults_are_one_env_in_one_process() -> None:
    s = resolve(doc(train_steps=300))
    assert (s.train_envs, s.sim_processes, s.shard) == (1, 1, 0)
    assert s.env_schedule() == s.schedule
    assert s.shard_envs() == [0]


@pytest.mark.parametrize("steps, envs", [(300, 2), (301, 2), (1000, 3), (7, 7)])
def test_each_env_runs_every_subtask_for_steps_divided_by_n(steps: int, envs: int) -> None:
    s = resolve(doc(train_steps=steps, train_envs=envs))
    assert s.train_envs == envs
    assert [t.steps for t in s.env_schedule().subtasks] == [steps // envs] * 3
    assert [t.track for t in s.env_schedule().subtasks] == [t.track for t in s.schedule.subtasks]
    # the experiment's own schedule (what config.json stores, and re-resolves) is unsplit
    assert [t.steps for t in s.schedule.subtasks] == [steps] * 3


def test_a_user_schedule_is_split_per_subtask() -> None:
    subtasks = [{"track": "straight", "steps": 10}, {"track": "zero", "steps": 7}]
    s = resolve(doc(schedule=subtasks, train_envs=3))
    assert [t.steps for t in s.env_schedule().subtasks] == [3, 2]


@pytest.mark.parametrize(
    "experiment, field",
    [
        ({"train_envs": 0}, r"\[experiment\]\.train_envs"),
        ({"train_envs": "x"}, r"\[experiment\]\.train_envs"),
        ({"train_envs": 2.0}, r"\[experiment\]\.train_envs"),
        ({"train_envs": True}, r"\[experiment\]\.train_envs"),
        ({"train_envs": 65}, r"\[experiment\]\.train_envs"),
        ({"train_envs": 2, "sim_processes": 3}, r"\[experiment\]\.sim_processes"),
        ({"sim_processes": 0}, r"\[experiment\]\.sim_processes"),
        ({"train_envs": 2, "realtime": True}, r"\[experiment\]\.train_envs.*realtime"),
        ({"train_envs": 4, "train_steps": 3}, r"\[experiment\]\.train_envs.*train_steps"),
    ],
)
def test_bad_values_are_refused_naming_the_field(experiment: dict[str, Any], field: str) -> None:
    with pytest.raises(ConfigError, match=field):
        resolve(doc(**experiment))


def test_steps_too_few_for_the_envs_in_one_subtask_name_that_subtask() -> None:
    subtasks = [{"track": "straight", "steps": 10}, {"track": "zero", "steps": 1}]
    with pytest.raises(ConfigError, match=r"sub-task 1 \(zero\).*steps 1"):
        resolve(doc(schedule=subtasks, train_envs=2))


def test_shards_split_the_envs_round_robin() -> None:
    s = resolve(doc(train_steps=100, train_envs=5, sim_processes=2))
    assert with_shard(s, 0).shard_envs() == [0, 2, 4]
    assert with_shard(s, 1).shard_envs() == [1, 3]
    four = resolve(doc(train_steps=100, train_envs=4, sim_processes=4))
    assert [with_shard(four, k).shard_envs() for k in range(4)] == [[0], [1], [2], [3]]


@pytest.mark.parametrize("shard", [2, 5, -1])
def test_a_shard_outside_the_processes_is_refused(shard: int) -> None:
    s = resolve(doc(train_steps=100, train_envs=2, sim_processes=2))
    with pytest.raises(ConfigError, match=r"--shard.*sim_processes"):
        with_shard(s, shard)


# -- runners ----------------------------------------------------------------------------------
def test_env_0_is_the_one_env_runs_runner_with_its_share_of_the_steps() -> None:
    one = core(resolve(doc(train_steps=40))).train_runner(0)
    two = core(resolve(doc(train_steps=40, train_envs=2))).train_runner(0)
    assert (two.env_id, two.seed, two.stream, two.announce) == (
        one.env_id, one.seed, one.stream, one.announce,
    )  # fmt: skip
    assert two.env_id == train_env_id(0) == "train" and two.stream == "train"
    assert [p.steps for p in one.phases] == [40] * 3
    assert [p.steps for p in two.phases] == [20] * 3
    assert [(p.track, p.world) for p in two.phases] == [(p.track, p.world) for p in one.phases]
    # the same world, so the same frames for the same actions until the shorter sub-task ends
    a, b = one.start(), two.start()
    rng = np.random.default_rng(0)
    for _ in range(19):
        action = int(rng.integers(0, 9))
        a += one.apply(action)
        b += two.apply(action)
    frames_a = [m for m in a if isinstance(m, Frame)]
    frames_b = [m for m in b if isinstance(m, Frame)]
    assert len(frames_a) == len(frames_b) >= 20
    for fa, fb in zip(frames_a, frames_b, strict=True):
        assert encode(fa) == encode(fb)


def test_env_1_has_its_own_deterministic_worlds() -> None:
    settings = resolve(doc(train_steps=40, train_envs=2))
    env0 = core(settings).train_runner(0)
    env1 = core(settings).train_runner(1)
    again = core(settings).train_runner(1)
    assert (env1.env_id, env1.stream, env1.seed, env1.announce) == ("train-1", "train-1", 1, True)
    f0, f1, f1_again = first_frame(env0), first_frame(env1), first_frame(again)
    assert f1.env == "train-1"
    assert not np.array_equal(f0.image, f1.image)  # another stream, another camera noise
    assert encode(f1) == encode(f1_again)  # reproducible


# -- the core ---------------------------------------------------------------------------------
def test_a_shard_opens_only_its_training_envs(tmp_path: Path) -> None:
    settings = resolve(doc(train_steps=40, train_envs=3, sim_processes=2))
    sent: list[Message] = []
    shard0 = core(with_shard(settings, 0), tmp_path, sent)
    shard1 = core(with_shard(settings, 1), tmp_path, sent)
    assert (shard0.service_name, shard1.service_name) == ("simulator", "simulator-1")
    # each shard awaits the other before its envs start
    assert (shard0.wait_for, shard1.wait_for) == ({"simulator-1"}, {"simulator"})
    shard0.on_alive("learner", True)
    assert not shard0.started and shard0.envs == {}
    start(shard0)
    assert sorted(shard0.envs) == ["train", "train-2"]
    start(shard1)
    assert sorted(shard1.envs) == ["train-1"]
    for env in ("train", "train-1", "train-2"):
        events = [m for m in sent if isinstance(m, SubtaskEvent) and m.env == env]
        frames = [m for m in sent if isinstance(m, Frame) and m.env == env]
        assert [(e.kind, e.index, e.steps) for e in events] == [("start", 0, 13)]
        assert len(frames) == 1 and frames[0].first and frames[0].env == env
    # no recovery state with several envs: no checkpoint, no action log, even after steps
    for shard in (shard0, shard1):
        for runner in list(shard.envs.values()):
            for _ in range(13):
                step(shard, runner, 1)
    assert not (tmp_path / "state").exists()
    assert all(r.phase_index == 1 for r in [*shard0.envs.values(), *shard1.envs.values()])


def test_one_env_still_checkpoints_and_logs(tmp_path: Path) -> None:
    sim = core(resolve(doc(train_steps=40, checkpoint_every=5)), tmp_path)
    start(sim)
    assert sorted(sim.envs) == ["train"]
    for _ in range(5):
        step(sim, sim.envs["train"], 1)
    names = sorted(p.name for p in (tmp_path / "state").iterdir())
    assert "sim-actions.log" in names
    assert (tmp_path / "state" / "sim-actions.log").stat().st_size == 5 * 9  # a record a step
    assert len([n for n in names if n.startswith("sim-train-")]) == 2  # at step 0 and 5


def test_commands_of_another_shards_env_are_not_rejections() -> None:
    settings = resolve(doc(train_steps=40, train_envs=2, sim_processes=2))
    sent: list[Message] = []
    sim = core(with_shard(settings, 0), sent=sent)
    start(sim)
    sent.clear()
    sim.on_command("train-1", Command.of("train-1", 0, 3, 0))  # theirs: dropped
    assert sent == [] and sim.rejects.as_dict() == {}
    first = sim.envs["train"].pending
    assert first is not None
    sim.on_command("train", Command.of("train", first.seq, 3, 0))  # mine: stepped
    assert [(m.env, m.seq, m.applied_action) for m in sent if isinstance(m, Frame)] == [
        ("train", first.seq + 1, 3)
    ]
    assert sim.rejects.as_dict() == {}
    sim.on_command("eval-7", Command.of("eval-7", 0, 3, 0))
    assert sim.rejects.as_dict() == {"unknown_env": 1}  # an unknown env still is one


def control(sim: SimulatorCore, op: ControlOp, env: str) -> EnvControlReply:
    reply, _ = sim.on_control(EnvControl(op=op, env=env, track="straight", overrides={}, seed=3,
                                         from_seq=0))  # fmt: skip
    return reply


def test_replay_is_refused_with_several_envs(tmp_path: Path) -> None:
    sim = core(resolve(doc(train_steps=40, train_envs=2)), tmp_path)
    start(sim)
    reply = control(sim, "replay", "train")
    assert not reply.ok and reply.error == "replay needs train_envs = 1"


def test_the_evaluator_cannot_open_or_close_a_training_env() -> None:
    sim = core(resolve(doc(train_steps=40, train_envs=3, sim_processes=2)))
    start(sim)
    for env in ("train", "train-1", "train-2"):
        for op in ("open", "close"):
            reply = control(sim, op, env)
            assert not reply.ok and "training env" in reply.error, (op, env)
    assert sorted(sim.envs) == ["train", "train-2"]
    assert control(sim, "open", "eval-0").ok and "eval-0" in sim.envs
