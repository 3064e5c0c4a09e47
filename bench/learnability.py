"""Benchmark (not a test): is the world learnable, and how hard is it? Prints one JSON object.

For each track and world: train the 33-state Q-table (preset ``qtable``, docs/METHODS.md) in
process for ``--steps`` (a run of one sub-task through ``InProcessRun``, the runner of
``trackshift up --transport inproc``: epsilon starts at 1 and decays), and let its evaluator run
the frozen greedy policy for ``--eval-steps`` on its own fresh env; then run three hand
controllers on the same evaluation world (the seed the evaluator's env has): slow bang-bang, slow
proportional over the 9 actions (the controller of the simulator tests) and a
proportional-derivative one. Reported: reward per step, its fraction of the maximum 0.5, line
losses (terminations), truncations (an open track's end reached) and episodes. The reference
build's figures (docs/WORLD.md; default world, r = 1 m, 50,000 steps): the Q-table trains at
0.16-0.23 reward per step and loses the line 600-1,100 times; hand controllers hold every track,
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
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from bench.in_process import run_experiment
from protocol.keys import TRAIN_ENV, is_eval_env_id
from protocol.messages import Frame, Message
from services.evaluator.plan import Cell, eval_seed
from services.simulator.controllers import CONTROLLERS, Controller
from services.simulator.runner import phase_seed
from services.simulator.sim import Simulation, StepResult
from services.simulator.world import WorldConfig, apply_overrides, named_world

MAX_REWARD = 0.5
"""The reward's maximum (d = 50), for the fraction-of-maximum figures."""

DEFAULT_WORLD = named_world("default")
BENCH_WORLDS: dict[str, tuple[str, dict[str, Any]]] = {
    "default": ("default", {}),
    "ideal": ("ideal", {}),
    "latency_only": ("ideal", {"latency_steps": DEFAULT_WORLD.latency_steps}),
    "lag_only": ("ideal", {"motor_time_constant": DEFAULT_WORLD.motor_time_constant}),
    "no_latency": ("default", {"latency_steps": 0}),
    "no_lag": ("default", {"motor_time_constant": 0.0}),
}
"""World name -> (the simulator's named world, ``[world]`` overrides). Bench-only:
``latency_only`` / ``lag_only`` put one of the default's two knobs on the ideal world;
``no_latency`` / ``no_lag`` take one off the default (noise and bias stay), the two readings of
"latency alone or lag alone"."""


def bench_world(name: str) -> WorldConfig:
    """The world ``name`` of :data:`BENCH_WORLDS` as the simulator builds it."""
    base, overrides = BENCH_WORLDS[name]
    return apply_overrides(named_world(base), overrides)


# -- running --------------------------------------------------------------------------------


class Tally:
    """Rewards, line losses, truncations and episodes over a run of steps."""

    def __init__(self, episodes: int = 0) -> None:
        """:param episodes: episodes already begun."""
        self.steps = 0
        self.total = 0.0
        self.lost = 0
        self.truncated = 0
        self.episodes = episodes

    def add(self, result: StepResult) -> bool:
        """Count a step; True when the episode ended (the caller resets)."""
        self.steps += 1
        self.total += result.reward
        ended = result.terminated or result.truncated
        self.lost += int(result.terminated)
        self.truncated += int(result.truncated)
        return ended

    def add_frame(self, frame: Frame) -> None:
        """Count a frame: a first frame opens an episode, any other is a step. A sub-task's
        last frame is marked truncated by the schedule, not by the track: not counted so."""
        if frame.first:
            self.episodes += 1
            return
        self.steps += 1
        self.total += frame.reward
        self.lost += int(frame.terminated)
        self.truncated += int(frame.truncated and not frame.subtask_end)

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


class RunTally:
    """The training stream (whole, and its last ``tail`` steps) and the evaluation envs' frames
    of an in-process run, as they pass (an ``InProcessRun`` watch).

    :param steps: the run's training steps.
    :param tail: the last steps counted apart (exploration has decayed by then).
    """

    def __init__(self, steps: int, tail: int) -> None:
        self.tail_from = steps - tail
        """Training frames with a larger step are the tail's."""
        self.whole = Tally()
        self.last = Tally(episodes=1)  # the episode running when the tail starts
        self.greedy = Tally()

    def __call__(self, msg: Message) -> None:
        """Look at one message (called for each)."""
        if not isinstance(msg, Frame):
            return
        if msg.env == TRAIN_ENV:
            self.whole.add_frame(msg)
            if msg.step > self.tail_from:
                self.last.add_frame(msg)
        elif is_eval_env_id(msg.env):
            self.greedy.add_frame(msg)


def evaluate_controller(controller: Controller, sim: Simulation, steps: int) -> dict[str, Any]:
    """A hand controller for ``steps`` steps."""
    tally = Tally(episodes=1)  # the run starts in an episode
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


def experiment(track: str, world_name: str, seed: int, args: argparse.Namespace) -> dict[str, Any]:
    """The experiment of one case: the Q-table on one sub-task, its last policy evaluated."""
    base, overrides = BENCH_WORLDS[world_name]
    return {
        "experiment": {
            "preset": "qtable",
            "seed": seed,
            "world": base,
            "schedule": [{"track": track, "steps": args.steps}],
            "eval_steps": args.eval_steps,
        },
        "world": dict(overrides),
        "evaluator": {"matrix": False, "curve_steps": 0, "record": False},
    }


def run_case(track: str, world_name: str, seed: int, args: argparse.Namespace) -> dict[str, Any]:
    """Q-table training + greedy evaluation + hand controllers on one track, world and seed."""
    start = time.perf_counter()
    tally = RunTally(args.steps, args.tail)
    run, results = run_experiment(experiment(track, world_name, seed, args), watch=tally)
    assert results is not None  # evaluated
    trained: dict[str, Any] = dict(tally.whole.report())
    trained[f"last_{args.tail}"] = tally.last.report()
    trained["final_epsilon"] = round(float(run.learner.agent.epsilon), 4)
    # The controllers on the evaluator's world: its env's seed for the one sub-task's setting.
    cell = Cell(row=1, version=1, column=0, steps=args.eval_steps)
    world_seed = phase_seed(eval_seed(seed, cell), "eval", 0)
    controllers = {}
    for make in CONTROLLERS:
        controller = make()
        sim = Simulation(track, bench_world(world_name), seed=world_seed)
        controllers[controller.name] = evaluate_controller(controller, sim, args.eval_steps)
    return {
        "track": track,
        "world": world_name,
        "seed": seed,
        "qtable_train": trained,
        "qtable_greedy": tally.greedy.report(),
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
