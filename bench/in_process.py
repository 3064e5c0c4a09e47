"""The training loop of ``trackshift up`` in one process without Zenoh: same agent, same simulator.

The simulator's :class:`EnvRunner` and the learner's agent are driven exactly as the two nodes drive
them (the learner node's frame handling is mirrored in :func:`_answer`): the same schedule, world,
preset and seed, the same snapshot at each sub-task's end; only the wire (codec, Zenoh, three
processes) is missing. Its rate divided into the end-to-end rate is the cost of distribution.

    .venv/bin/python bench/in_process.py --preset dqn-er --train-steps 3000
"""

from __future__ import annotations

import argparse
import json
import sys
import time
import tomllib
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from protocol.messages import Frame
from services.common.config_file import check_document
from services.learner.agents import make_agent
from services.learner.settings import resolve as resolve_learner
from services.policy.observation import Observation
from services.simulator.floor import floor_for
from services.simulator.runner import EnvRunner, Phase
from services.simulator.settings import resolve as resolve_sim
from services.simulator.settings import world_for
from services.simulator.tracks import load_track


class _Learner:
    """The learner node's frame handling (services/learner/node.py ``_on_frame``), no wire.

    With ``act_first`` the action is chosen before the frame's updates, as the node does; in one
    process nothing overlaps them, so only the order (and so what is learned) changes.
    """

    def __init__(self, agent: Any, act_first: bool = False) -> None:
        self.agent = agent
        self.act_first = act_first
        self.subtask = -1
        self.prev_action: int | None = None
        self.steps = 0
        self.reward = 0.0

    def answer(self, frame: Frame) -> int | None:
        if frame.subtask != self.subtask:
            self.subtask = frame.subtask
            self.agent.on_subtask_start(frame.subtask)
        obs = Observation(frame.image, frame.deviation)
        final = frame.terminated or frame.truncated
        pending = False
        if frame.first or self.prev_action is None:
            self.agent.reset(obs)
        else:
            self.agent.observe(
                self.prev_action, frame.reward, obs, frame.terminated, frame.truncated
            )
            self.steps += 1
            self.reward += frame.reward
            pending = True
            if final or frame.subtask_end or not self.act_first:
                self.agent.learn()
                pending = False
        if frame.subtask_end:
            self.agent.on_subtask_end(frame.subtask)
            self.agent.snapshot()  # the node freezes and announces one here
        if final:
            self.prev_action = None
            return None
        self.prev_action = self.agent.act()
        if pending:  # act first: the node publishes the command, then learns
            self.agent.learn()
        return self.prev_action


def run(
    preset: str, train_steps: int, seed: int = 1, overrides: dict[str, Any] | None = None
) -> dict[str, Any]:
    """Train ``preset`` on the paper schedule with ``train_steps`` a sub-task, in process.

    :param preset: learner preset name.
    :param train_steps: steps of each of the three sub-tasks.
    :param seed: experiment seed (the same one ``trackshift up --seed`` takes).
    :param overrides: learner fields over the preset (a config file's ``[learner]`` table).
    :returns: steps, wall and CPU seconds (first frame to the schedule's end), steps/s without
        and with the one-off floor rendering, reward per step.
    """
    doc = check_document(
        {
            "experiment": {"preset": preset, "seed": seed, "train_steps": train_steps},
            "learner": dict(overrides or {}),
        }
    )
    sim = resolve_sim(doc)
    config = resolve_learner(doc).config
    learner = _Learner(make_agent(config, seed), act_first=config.act_first)
    phases = [
        Phase(s.track, world_for(sim.world, s), s.steps, dict(s.overrides))
        for s in sim.schedule.subtasks
    ]
    runner = EnvRunner("train", phases, sim.seed, announce=True)
    # The floors are rendered on a track's first use, once per process (seconds each): render
    # them here, timed apart, so the loop's rate and this one-off cost can be told apart. The
    # simulator node renders the first sub-task's floor before its first frame (outside the
    # evaluator's timing) and every later new track inside it.
    renders: dict[str, float] = {}
    for track in dict.fromkeys(p.track for p in phases):
        t0 = time.perf_counter()
        floor_for(load_track(track))
        renders[track] = time.perf_counter() - t0
    render_in_loop = sum(v for k, v in renders.items() if k != phases[0].track)
    t0, c0 = time.perf_counter(), time.process_time()
    messages = runner.start()
    while True:
        action = None
        for msg in messages:
            if isinstance(msg, Frame):
                a = learner.answer(msg)
                if a is not None:
                    action = a
        if runner.done or action is None:
            break
        messages = runner.apply(action)
    wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    return {
        "preset": preset,
        "learner": dict(overrides or {}),
        "train_steps": learner.steps,
        "wall_s": round(wall, 3),
        "steps_per_s": round(learner.steps / wall, 1),
        "floor_render_s": {k: round(v, 3) for k, v in renders.items()},
        # What the node's timed loop also includes: the later sub-tasks' floors.
        "steps_per_s_with_render": round(learner.steps / (wall + render_in_loop), 1),
        # CPU time of this process: less sensitive than wall time to the machine's other load.
        "cpu_s": round(cpu, 3),
        "steps_per_cpu_s": round(learner.steps / cpu, 1),
        "reward_per_step": round(learner.reward / max(learner.steps, 1), 4),
    }


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--preset", default="qtable")
    p.add_argument("--train-steps", type=int, default=3000, help="steps of each sub-task")
    p.add_argument("--seed", type=int, default=1)
    p.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="FIELD=VALUE",
        help="learner override, a TOML value (e.g. reference_period=3); repeatable",
    )
    args = p.parse_args(argv)
    overrides: dict[str, Any] = {}
    for item in args.set:
        name, sep, value = item.partition("=")
        if not sep:
            p.error(f"--set {item!r}: expected FIELD=VALUE")
        overrides[name.strip()] = tomllib.loads(f"v = {value}")["v"]
    print(json.dumps(run(args.preset, args.train_steps, args.seed, overrides), indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
