"""Steps/s of a learner acting in N training envs at once, end to end.

For each N: ``trackshift up`` with ``[experiment] train_envs = N`` (the paper schedule, every
sub-task's steps split over the envs, so every N learns from the same number of environment
steps, one update each) and the simulators spread over ``sim_processes`` processes; the rate is
all envs' training steps per second (results.json ``timing.env_steps_per_s``). Ratios are
against N = 1 in the same bench run.

    .venv/bin/python bench/scaling.py --envs 1 2 4 8 --train-steps 4000
    .venv/bin/python bench/scaling.py --envs 1 4 --sim-processes 1   # every env in one process
    .venv/bin/python bench/scaling.py --envs 1 4 --act-first   # updates overlap the steps
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from bench.machine import load
from bench.up_run import UpSpec, run_up


def one(
    preset: str,
    n: int,
    processes: int,
    train_steps: int,
    eval_steps: int,
    seed: int,
    learner: dict[str, Any] | None = None,
) -> dict[str, Any]:
    """One run with ``n`` envs over ``processes`` simulator processes."""
    experiment = {"train_envs": n, "sim_processes": processes}
    out: dict[str, Any] = {"train_envs": n, "sim_processes": processes, "load_before": load()}
    spec = UpSpec(preset, train_steps, eval_steps, seed, learner=learner or {},
                  experiment=experiment)  # fmt: skip
    res = run_up(spec)
    timing = res.get("timing", {})
    out["steps_per_s"] = timing.get("env_steps_per_s", timing.get("train_steps_per_s"))
    out["end_to_end"] = res
    out["load_after"] = load()
    return out


def run(
    preset: str,
    envs: list[int],
    train_steps: int,
    eval_steps: int,
    seed: int = 1,
    sim_processes: int | None = None,
    learner: dict[str, Any] | None = None,
) -> dict[str, Any]:
    """:func:`one` for each N; ``ratio`` = steps/s against the first N's (normally N = 1).

    :param sim_processes: simulator processes of every run (None: one per env, at most N).
    :param learner: ``[learner]`` overrides of every run (e.g. ``{"act_first": True}``).
    """
    rows = []
    for n in envs:
        processes = min(n, sim_processes or n)
        rows.append(one(preset, n, processes, train_steps, eval_steps, seed, learner))
    base = rows[0].get("steps_per_s")
    for row in rows:
        rate = row.get("steps_per_s")
        row["ratio"] = round(rate / base, 3) if rate and base else None
    return {
        "bench": "scaling",
        "preset": preset,
        "train_steps_per_subtask": train_steps,
        "eval_steps_per_policy": eval_steps,
        "seed": seed,
        "learner": dict(learner or {}),
        "runs": rows,
        "errors": [r["train_envs"] for r in rows if "error" in r["end_to_end"]],
    }


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--preset", default="dqn-er")
    p.add_argument("--envs", type=int, nargs="+", default=[1, 2, 4, 8])
    p.add_argument("--train-steps", type=int, default=4000, help="steps of each sub-task, all envs")
    p.add_argument("--eval-steps", type=int, default=200)
    p.add_argument("--seed", type=int, default=1)
    p.add_argument(
        "--sim-processes", type=int, default=None, help="simulator processes (default: one per env)"
    )
    p.add_argument(
        "--act-first", action="store_true", help="[learner] act_first = true in every run"
    )
    args = p.parse_args(argv)
    learner = {"act_first": True} if args.act_first else {}
    doc = run(args.preset, args.envs, args.train_steps, args.eval_steps, args.seed,
              args.sim_processes, learner)  # fmt: skip
    print(json.dumps(doc, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
