"""Benchmark (not a test): learning on the straight track in process, no Zenoh.

Two parts, each printing one JSON object:
  * ``--part learn``: train a preset (default dqn-er) for ``--steps`` on the straight, then run the
    frozen greedy policy (a snapshot rebuilt by ``GreedyPolicy``) for ``--eval-steps`` on a fresh
    simulation and report its reward per step (the "last policy" metric);
  * ``--part speed``: in-process steps/s of every preset (simulator + agent), measured in the
    third sub-task so that GEM/A-GEM have two earlier memories to project against; the steps are
    split into ``--windows`` windows and the best / median agent time per step is reported, in
    wall and in thread CPU time (the machine is shared), with the 1-minute load average.

    .venv/bin/python bench/learn_straight.py --part speed
    .venv/bin/python bench/learn_straight.py --part learn --preset dqn-er --steps 50000
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from services.learner.agents import make_agent
from services.learner.presets import PRESETS, get_preset
from services.policy.greedy import GreedyPolicy
from services.policy.observation import Observation
from services.simulator.sim import Simulation


def _obs(result) -> Observation:
    return Observation(result.image, result.deviation)


def train(agent, sim: Simulation, steps: int) -> dict[str, float]:
    """``steps`` training steps; returns reward per step, terminations and timing."""
    first = sim.reset()
    agent.reset(_obs(first))
    total, lost, agent_time, agent_cpu = 0.0, 0, 0.0, 0.0
    start = time.perf_counter()
    for _ in range(steps):
        t0, c0 = time.perf_counter(), time.thread_time()
        action = agent.act()
        agent_time += time.perf_counter() - t0
        agent_cpu += time.thread_time() - c0
        res = sim.step(action)
        obs = _obs(res)
        t0, c0 = time.perf_counter(), time.thread_time()
        agent.step(action, res.reward, obs, res.terminated, res.truncated)
        agent_time += time.perf_counter() - t0
        agent_cpu += time.thread_time() - c0
        total += res.reward
        if res.terminated or res.truncated:
            lost += int(res.terminated)
            agent.reset(_obs(sim.reset()))
    wall = time.perf_counter() - start
    return {
        "reward_per_step": total / steps,
        "terminations": lost,
        "steps_per_s": steps / wall,
        "agent_ms_per_step": agent_time / steps * 1e3,
        # CPU time of this thread (torch runs on one): less inflated by other jobs than wall time
        "agent_cpu_ms_per_step": agent_cpu / steps * 1e3,
    }


def evaluate(policy: GreedyPolicy, sim: Simulation, steps: int) -> dict[str, float]:
    """The frozen policy for ``steps`` steps: reward per step and terminations."""
    res = sim.reset()
    policy.reset(_obs(res))
    total, lost = 0.0, 0
    for _ in range(steps):
        res = sim.step(policy.act(_obs(res)))
        total += res.reward
        if res.terminated or res.truncated:
            lost += int(res.terminated)
            res = sim.reset()
            policy.reset(_obs(res))
    return {"reward_per_step": total / steps, "terminations": lost}


def part_learn(args: argparse.Namespace) -> dict[str, object]:
    overrides = json.loads(args.overrides) if args.overrides else {}
    config = get_preset(args.preset, overrides)
    agent = make_agent(config, seed=args.seed)
    agent.on_subtask_start(0)
    before = agent.snapshot()
    sim = Simulation(args.track, args.world, seed=args.seed)
    out: dict[str, object] = {"preset": args.preset, "overrides": overrides, "seed": args.seed}
    eval_seed = args.seed + 10_000
    policy0 = GreedyPolicy.from_snapshot(before.kind, before.metadata, before.weights, seed=1)
    out["untrained"] = evaluate(
        policy0, Simulation(args.track, args.world, eval_seed), args.eval_steps
    )
    curve = []
    chunk = max(1, args.steps // args.checkpoints)
    done = 0
    while done < args.steps:
        n = min(chunk, args.steps - done)
        stats = train(agent, sim, n)
        done += n
        snap = agent.snapshot()
        policy = GreedyPolicy.from_snapshot(snap.kind, snap.metadata, snap.weights, seed=1)
        greedy = evaluate(policy, Simulation(args.track, args.world, eval_seed), args.eval_steps)
        curve.append({"steps": done, "train": stats, "last_policy": greedy})
        print(json.dumps(curve[-1]), file=sys.stderr, flush=True)
    out["curve"] = curve
    out["last_policy_reward_per_step"] = curve[-1]["last_policy"]["reward_per_step"]
    return out


def part_speed(args: argparse.Namespace) -> dict[str, object]:
    results = {}
    overrides = json.loads(args.overrides) if args.overrides else {}
    for name in args.presets or list(PRESETS):
        agent = make_agent(get_preset(name, overrides), seed=args.seed)
        sim = Simulation(args.track, args.world, seed=args.seed)
        warm = 20_000 if name.startswith("qtable") else args.warmup
        n = 50_000 if name.startswith("qtable") else args.speed_steps
        for index in range(3):  # fill memories of two earlier sub-tasks, then measure the third
            agent.on_subtask_start(index)
            train(agent, sim, warm)
        windows = [train(agent, sim, max(1, n // args.windows)) for _ in range(args.windows)]
        cpu = sorted(w["agent_cpu_ms_per_step"] for w in windows)
        wall = sorted(w["agent_ms_per_step"] for w in windows)
        results[name] = {
            "steps_per_s_best": round(max(w["steps_per_s"] for w in windows), 1),
            "agent_ms_per_step_best": round(wall[0], 4),
            "agent_cpu_ms_per_step_best": round(cpu[0], 4),
            "agent_cpu_ms_per_step_median": round(cpu[len(cpu) // 2], 4),
            "steps": n,
            "loadavg_1min": float(Path("/proc/loadavg").read_text().split()[0]),
        }
        print(name, results[name], file=sys.stderr, flush=True)
    return {
        "part": "speed",
        "track": args.track,
        "world": args.world,
        "overrides": overrides,
        "results": results,
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--part", choices=["learn", "speed"], default="learn")
    parser.add_argument("--preset", default="dqn-er")
    parser.add_argument("--overrides", default="", help="JSON object of LearnerConfig overrides")
    parser.add_argument("--presets", nargs="*", help="speed: presets to measure (default: all)")
    parser.add_argument("--steps", type=int, default=50_000)
    parser.add_argument("--eval-steps", type=int, default=5_000)
    parser.add_argument(
        "--checkpoints", type=int, default=5, help="greedy evaluations during training"
    )
    parser.add_argument("--warmup", type=int, default=300)
    parser.add_argument("--speed-steps", type=int, default=500)
    parser.add_argument(
        "--windows",
        type=int,
        default=5,
        help="speed: windows the steps are split into (best/median)",
    )
    parser.add_argument("--track", default="straight")
    parser.add_argument("--world", default="default")
    parser.add_argument("--seed", type=int, default=1)
    args = parser.parse_args()
    result = part_learn(args) if args.part == "learn" else part_speed(args)
    print(json.dumps(result))


if __name__ == "__main__":
    main()
