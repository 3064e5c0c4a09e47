"""The evaluation's noise floor (docs/RESULTS.md, "The continual-learning benchmark").

One frozen policy of a finished run, benchmarked on a setting exactly as the run's evaluator
benchmarked it (the same blocks, start-pose draws and seeds: the simulator's EnvRunner and the
evaluator's EvalJob, in process), under the evaluation seeds of experiment seeds 1..N instead of
only the run's own. The spread of the cell's value over those seeds is the noise of one
evaluation: a difference between two cells smaller than it is not resolved. The run's own seed
must give back the value in its results.json, which checks that this is the evaluator's protocol.
Run from the repository root::

    .venv/bin/python experiments/benchmark/noise_floor.py RUN_DIR [--row R] [--seeds 10]

Prints JSON: per setting column, the value under each seed, their mean and sample SD, the mean
of the within-cell standard errors (blocks), and whether the run's own seed reproduced
results.json.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path
from typing import Any

import numpy as np

from protocol.codec import decode
from protocol.messages import Frame, PolicySnapshot
from services.evaluator.jobs import EvalJob
from services.evaluator.plan import Cell, eval_seed
from services.policy.greedy import GreedyPolicy
from services.policy.observation import Observation
from services.simulator.runner import EnvRunner, Phase
from services.simulator.world import apply_overrides, named_world


def block_value(
    snapshot: PolicySnapshot,
    setting: dict[str, Any],
    eval_overrides: dict[str, Any],
    base: Any,
    seed: int,
    cell: Cell,
) -> float:
    """Reward per step of one evaluation block, as the evaluator and simulator compute it."""
    overrides = {**setting["overrides"], **eval_overrides}
    phase = Phase.of(setting["track"], base, None, overrides)
    runner = EnvRunner("eval-noise", [phase], eval_seed(seed, cell), stream="eval")
    policy = GreedyPolicy.from_snapshot(
        snapshot.kind, snapshot.metadata, snapshot.weights, seed=seed
    )
    job = EvalJob("noise", cell.column, cell.version, setting, cell.steps, "eval-noise",
                  policy=policy, make_obs=Observation)  # fmt: skip
    messages = runner.start()
    while True:
        action = None
        for m in messages:
            if isinstance(m, Frame):
                answer = job.on_frame(m)
                action = answer if answer is not None else action
        if job.done:
            return float(job.stats.as_dict()["reward_per_step"])
        if action is None:
            raise RuntimeError("the evaluation stopped without finishing its block")
        messages = runner.apply(action)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("run_dir", type=Path)
    parser.add_argument("--row", type=int, default=-1, help="matrix row (default: the last)")
    parser.add_argument("--seeds", type=int, default=10)
    args = parser.parse_args()
    results = json.loads((args.run_dir / "results.json").read_text())
    config = json.loads((args.run_dir / "config.json").read_text())
    matrix = results["matrix"]
    rows = matrix["rows"]
    row = args.row if args.row >= 0 else len(rows) - 1
    version = int(rows[row]["policy_version"])
    path = args.run_dir / "snapshots" / f"v{version:05d}.snap"
    snapshot = decode(path.read_bytes(), PolicySnapshot)
    base = apply_overrides(named_world(config["experiment"]["world"]), config.get("world", {}))
    blocks = int(matrix["eval_blocks"])
    block_steps = int(matrix["block_steps"])
    eval_overrides = dict(matrix["eval_overrides"])
    own_seed = int(results["seed"])
    columns = sorted(set(results["setting_of_column"]))
    out: dict[str, Any] = {"run": str(args.run_dir), "row": row, "policy_version": version,
                           "blocks": blocks, "block_steps": block_steps, "columns": {}}  # fmt: skip
    for column in columns:
        setting = {k: results["settings"][column][k] for k in ("track", "overrides")}
        values, errors = {}, []
        for seed in sorted({own_seed, *range(1, args.seeds + 1)}):
            cells = [Cell(row, version, column, block_steps, 0, b) for b in range(blocks)]
            parts = [block_value(snapshot, setting, eval_overrides, base, seed, c) for c in cells]
            values[seed] = float(np.mean(parts))
            if blocks > 1:
                errors.append(float(np.std(parts, ddof=1)) / math.sqrt(blocks))
        sample = [values[s] for s in range(1, args.seeds + 1)]
        recorded = matrix["reward_per_step"][row][column]
        same = math.isclose(values[own_seed], recorded, rel_tol=0, abs_tol=1e-12)
        out["columns"][str(column)] = {
            "setting": setting,
            "values": sample,
            "mean": float(np.mean(sample)),
            "sd_over_seeds": float(np.std(sample, ddof=1)) if len(sample) > 1 else None,
            "mean_block_se": float(np.mean(errors)) if errors else None,
            "reproduces_results": same,
        }
        print(json.dumps(out["columns"][str(column)]), file=sys.stderr, flush=True)
    print(json.dumps(out, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
