"""What the default learning curve costs: the same run with and without it, timed in one go.

Each preset runs ``trackshift up --transport inproc`` on the paper schedule twice per repeat:
once with the defaults (a periodic snapshot every ``snapshot_period`` training steps, each
benchmarked for ``curve_steps``) and once with ``--set learner.snapshot_period=0`` (no curve),
in alternating order so that a drift in the machine's load falls on both. The figure is the
ratio of CPU seconds (the run's process and its children; wall seconds printed beside), and the
runs' transfer matrices (rewards and line losses) are compared: a snapshot must not change what
is learned.

    .venv/bin/python bench/curve_cost.py --presets qtable,dqn-er --train-steps 10000
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from bench.machine import describe, git_state, load
from bench.up_run import children_cpu_s
from services.common.options import add_list
from services.learner.presets import PRESETS

REPO = Path(__file__).resolve().parents[1]
LEARNED = ("reward_per_step", "sum_reward", "line_losses")
"""The transfer matrix's entries that depend on what was learned."""


def one_run(
    preset: str, train_steps: int, eval_steps: int, curve: bool, out: Path
) -> dict[str, Any]:
    """One ``up`` run; its CPU and wall seconds and its results' transfer matrix."""
    argv = [sys.executable, "-m", "trackshift", "up", "--transport", "inproc", "--preset", preset,
            "--seed", "1", "--train-steps", str(train_steps), "--eval-steps", str(eval_steps),
            "--out", str(out), "--quiet"]  # fmt: skip
    if not curve:
        argv += ["--set", "learner.snapshot_period=0"]
    t0, cpu0 = time.perf_counter(), children_cpu_s()
    proc = subprocess.run(argv, cwd=REPO, capture_output=True, text=True, timeout=7200)
    wall, cpu = time.perf_counter() - t0, children_cpu_s() - cpu0
    if proc.returncode != 0:
        raise SystemExit(f"{' '.join(argv)} exited {proc.returncode}:\n{proc.stderr[-2000:]}")
    results = json.loads((out / "results.json").read_text())
    return {
        "cpu_s": round(cpu, 2),
        "wall_s": round(wall, 2),
        "curve_points": len(results.get("learning_curve", [])),
        # The learned values only: the policy versions are numbered differently when periodic
        # snapshots take versions between the sub-tasks' ones.
        "matrix": {k: results["matrix"][k] for k in LEARNED},
    }


def measure(preset: str, train_steps: int, eval_steps: int, repeats: int) -> dict[str, Any]:
    """``repeats`` pairs of runs of one preset, with and without the curve."""
    runs: dict[str, list[dict[str, Any]]] = {"with": [], "without": []}
    with tempfile.TemporaryDirectory(prefix="curve-cost-") as tmp:
        for r in range(repeats):
            order = (True, False) if r % 2 == 0 else (False, True)
            for curve in order:
                out = Path(tmp) / f"{preset}-{r}-{'with' if curve else 'without'}"
                runs["with" if curve else "without"].append(
                    one_run(preset, train_steps, eval_steps, curve, out)
                )
    cpu_with = sum(x["cpu_s"] for x in runs["with"])
    cpu_without = sum(x["cpu_s"] for x in runs["without"])
    wall_with = sum(x["wall_s"] for x in runs["with"])
    wall_without = sum(x["wall_s"] for x in runs["without"])
    matrices = [x.pop("matrix") for x in runs["with"] + runs["without"]]
    return {
        "preset": preset,
        "train_steps_per_subtask": train_steps,
        "eval_steps_per_policy": eval_steps,
        "runs": runs,
        "cpu_ratio_with_over_without": round(cpu_with / cpu_without, 4),
        "wall_ratio_with_over_without": round(wall_with / wall_without, 4),
        "same_matrix": all(m == matrices[0] for m in matrices),
    }


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    add_list(parser, "--presets", choices=tuple(PRESETS), help="presets (default qtable,dqn-er)")
    parser.add_argument("--train-steps", type=int, default=10_000, help="per sub-task")
    parser.add_argument("--eval-steps", type=int, default=5_000, help="per frozen policy")
    parser.add_argument("--repeats", type=int, default=2, help="pairs of runs per preset")
    args = parser.parse_args()
    doc: dict[str, Any] = {"machine": describe(), "git": git_state(), "pieces": []}
    for preset in args.presets or ["qtable", "dqn-er"]:
        before = load()
        piece = measure(preset, args.train_steps, args.eval_steps, args.repeats)
        piece["load_before"], piece["load_after"] = before, load()
        doc["pieces"].append(piece)
    print(json.dumps(doc, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
