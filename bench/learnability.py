"""Benchmark (not a test): is the world learnable, and how hard is it? Prints one JSON object.

For each track and world: train the 33-state Q-table (preset ``qtable``, docs/METHODS.md) in process
for ``--steps`` (one sub-task: epsilon starts at 1 and decays), freeze it, and run the greedy policy
for ``--eval-steps`` on a fresh simulation; then run three hand controllers on the same evaluation
simulation (same seed): slow bang-bang, slow proportional over the 9 actions (the controller of the
simulator tests) and a proportional-derivative one. Reported: reward per step, its fraction of the
maximum 0.5, line losses (terminations), truncations (an open track's end reached) and episodes. The
reference build's figures (docs/WORLD.md; default world, r = 1 m, 50,000 steps): the Q-table trains
at 0.16-0.23 reward per step and loses the line 600-1,100 times; hand controllers hold every track,
PD about 0.45 (89%); in the ideal world the Q-table reaches about 0.47 (94%).

    .venv/bin/python bench/learnability.py                 # 50,000 training steps
    .venv/bin/python bench/learnability.py --quick         # 5,000
    .venv/bin/python bench/learnability.py --tracks zero --worlds default lag_only --seeds 1 2

Worlds are the simulator's named worlds (``default``, ``ideal``) plus bench-only ones that test the
reference build's finding that latency alone or lag alone leaves the Q-table above 0.44:
``latency_only`` and ``lag_only`` (the ideal world with the default's latency, resp. motor lag),
``no_lag`` and ``no_latency`` (the default world without its motor lag, resp. latency).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from services.learner.agents import Agent, make_agent
from services.learner.presets import get_preset
from services.policy.greedy import GreedyPolicy
from services.policy.observation import Observation
from services.simulator.controllers import CONTROLLERS, Controller
from services.simulator.sim import Simulation, StepResult
from services.simulator.world import WorldConfig, apply_overrides, named_world

MAX_REWARD = 0.5
"""The reward's maximum (d = 50), for the fraction-of-maximum figures."""

EVAL_SEED_OFFSET = 10_000
"""The evaluation simulation's seed is the run's seed plus this: fresh episodes, not training's."""

DEFAULT_WORLD = named_world("default")
BENCH_WORLDS: dict[str, Callable[[], WorldConfig]] = {
    "default": lambda: named_world("default"),
    "ideal": lambda: named_world("ideal"),
    "latency_only": lambda: apply_overrides(
        named_world("ideal"), {"latency_steps": DEFAULT_WORLD.latency_steps}
    ),
    "lag_only": lambda: apply_overrides(
        named_world("ideal"), {"motor_time_constant": DEFAULT_WORLD.motor_time_constant}
    ),
    "no_latency": lambda: apply_overrides(named_world("default"), {"latency_steps": 0}),
    "no_lag": lambda: apply_overrides(named_world("default"), {"motor_time_constant": 0.0}),
}
"""World name -> builder. Bench-only: ``latency_only`` / ``lag_only`` put one of the default's two
knobs on the ideal world; ``no_latency`` / ``no_lag`` take one off the default (noise and bias
stay), the two readings of "latency alone or lag alone"."""


# -- running --------------------------------------------------------------------------------


def _obs(result: StepResult) -> Observation:
    return Observation(result.image, result.deviation)


class Tally:
    """Rewards, line losses, truncations and episodes over a run of steps."""

    def __init__(self) -> None:
        self.steps = 0
        self.total = 0.0
        self.lost = 0
        self.truncated = 0
        self.episodes = 1  # the run starts in an episode

    def add(self, result: StepResult) -> bool:
        """Count a step; True when the episode ended (the caller resets)."""
        self.steps += 1
        self.total += result.reward
        ended = result.terminated or result.truncated
        self.lost += int(result.terminated)
        self.truncated += int(result.truncated)
        return ended

    def report(self) -> dict[str, float | int]:
        """Reward per step (and its fraction of the maximum), line losses, truncations, episodes."""
        per_step = self.total / max(1, self.steps)
        return {
            "reward_per_step": round(per_step, 4),
            "fraction_of_max": round(per_step / MAX_REWARD, 3),
            "reward_sum": round(self.total, 1),
            "line_losses": self.lost,
            "truncations": self.truncated,
            "episodes": self.episodes,
        }


def train(agent: Agent, sim: Simulation, steps: int, tail: int) -> dict[str, Any]:
    """``steps`` epsilon-greedy training steps with learning.

    :param tail: also report the last ``tail`` steps alone (exploration has decayed by then).
    """
    whole, last = Tally(), Tally()
    agent.reset(_obs(sim.reset()))
    for index in range(steps):
        action = agent.act()
        result = sim.step(action)
        agent.step(action, result.reward, _obs(result), result.terminated, result.truncated)
        in_tail = index >= steps - tail
        if in_tail:
            last.add(result)
        if whole.add(result):
            whole.episodes += 1
            last.episodes += int(in_tail)
            agent.reset(_obs(sim.reset()))
    out: dict[str, Any] = dict(whole.report())
    out[f"last_{tail}"] = last.report()
    out["final_epsilon"] = round(agent.epsilon, 4)
    return out


def evaluate_policy(policy: GreedyPolicy, sim: Simulation, steps: int) -> dict[str, Any]:
    """The frozen greedy policy (epsilon 0, no learning) for ``steps`` steps."""
    tally = Tally()
    result = sim.reset()
    policy.reset(_obs(result))
    for _ in range(steps):
        result = sim.step(policy.act(_obs(result)))
        if tally.add(result):
            tally.episodes += 1
            result = sim.reset()
            policy.reset(_obs(result))
    return tally.report()


def evaluate_controller(controller: Controller, sim: Simulation, steps: int) -> dict[str, Any]:
    """A hand controller for ``steps`` steps."""
    tally = Tally()
    result = sim.reset()
    controller.reset()
    for _ in range(steps):
        e = result.normalised_deviation
        assert e is not None  # a frame without an edge is terminal and was reset below
        result = sim.step(controller(e))
        if tally.add(result):
            tally.episodes += 1
            result = sim.reset()
            controller.reset()
    return tally.report()


def run_case(track: str, world_name: str, seed: int, args: argparse.Namespace) -> dict[str, Any]:
    """Q-table training + greedy evaluation + hand controllers on one track, world and seed."""
    world = BENCH_WORLDS[world_name]()
    start = time.perf_counter()
    agent = make_agent(get_preset("qtable"), seed=seed)
    agent.on_subtask_start(0)
    trained = train(agent, Simulation(track, world, seed=seed), args.steps, args.tail)
    snap = agent.snapshot()
    policy = GreedyPolicy.from_snapshot(snap.kind, snap.metadata, snap.weights, seed=seed)
    eval_seed = seed + EVAL_SEED_OFFSET
    greedy = evaluate_policy(policy, Simulation(track, world, seed=eval_seed), args.eval_steps)
    controllers = {}
    for make in CONTROLLERS:
        controller = make()
        sim = Simulation(track, world, seed=eval_seed)
        controllers[controller.name] = evaluate_controller(controller, sim, args.eval_steps)
    return {
        "track": track,
        "world": world_name,
        "seed": seed,
        "qtable_train": trained,
        "qtable_greedy": greedy,
        "controllers": controllers,
        "seconds": round(time.perf_counter() - start, 1),
    }


def machine_load() -> dict[str, Any]:
    """Load averages and core count: the machine is shared, so figures of time need them."""
    one, five, fifteen = os.getloadavg()
    return {"loadavg": [round(one, 2), round(five, 2), round(fifteen, 2)], "cpus": os.cpu_count()}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=50_000, help="Q-table training steps")
    parser.add_argument("--quick", action="store_true", help="5,000 training steps")
    parser.add_argument("--eval-steps", type=int, default=5_000)
    parser.add_argument(
        "--tail", type=int, default=10_000, help="also report the last N training steps"
    )
    parser.add_argument("--tracks", nargs="+", default=["straight", "zero", "slalom"])
    parser.add_argument(
        "--worlds", nargs="+", default=["default", "ideal"], choices=list(BENCH_WORLDS)
    )
    parser.add_argument("--seeds", nargs="+", type=int, default=[1])
    args = parser.parse_args()
    if args.quick:
        args.steps = 5_000
    for field in ("steps", "eval_steps", "tail"):
        if getattr(args, field) < 1:
            parser.error(f"--{field.replace('_', '-')}: must be >= 1")
    args.tail = min(args.tail, args.steps)
    started = time.perf_counter()
    load_before = machine_load()
    results = []
    for track in args.tracks:  # tracks one at a time: the machine's 2 cores are shared
        for world in args.worlds:
            for seed in args.seeds:
                case = run_case(track, world, seed, args)
                results.append(case)
                brief = {
                    "track": track,
                    "world": world,
                    "seed": seed,
                    "train": case["qtable_train"]["reward_per_step"],
                    "greedy": case["qtable_greedy"]["reward_per_step"],
                    "pd": case["controllers"]["pd"]["reward_per_step"],
                    "seconds": case["seconds"],
                }
                print(json.dumps(brief), file=sys.stderr, flush=True)
    out = {
        "bench": "learnability",
        "command": " ".join([".venv/bin/python", "bench/learnability.py", *sys.argv[1:]]),
        "steps": args.steps,
        "eval_steps": args.eval_steps,
        "preset": "qtable",
        "machine_before": load_before,
        "machine_after": machine_load(),
        "seconds": round(time.perf_counter() - started, 1),
        "results": results,
    }
    print(json.dumps(out))


if __name__ == "__main__":
    main()
