"""Hand-written run directories (results.json /1, /2 and /3, episodes.csv, traces) for report
tests."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

TRACKS = ("straight", "zero", "slalom")


def phase(sum_reward: float, steps: int, episodes: int, line_losses: int = 0) -> dict[str, Any]:
    return {
        "sum_reward": sum_reward,
        "episodes": episodes,
        "mean_episode_return": sum_reward / episodes if episodes else 0.0,
        "reward_per_step": sum_reward / steps if steps else 0.0,
        "steps": steps,
        "line_losses": line_losses,
    }


def results_doc(
    preset: str,
    seed: int,
    history_sums: list[float],
    last_sums: list[float],
    schema: int = 1,
    train_steps: int = 1000,
    eval_steps: int = 100,
    matrix: list[list[float | None]] | None = None,
    tracks: tuple[str, ...] = TRACKS,
) -> dict[str, Any]:
    """A results document; each sub-task has 10 training episodes and 2 evaluation episodes."""
    subs = []
    for i, track in enumerate(tracks):
        lp = phase(last_sums[i], eval_steps, 2)
        lp.update(eval_steps=eval_steps, policy_version=i + 1, action_counts=[0, 10, 50] + [i] * 6)
        subs.append(
            {
                "index": i,
                "track": track,
                "overrides": {},
                "train_steps": train_steps,
                "history": phase(history_sums[i], train_steps, 10, 3),
                "last_policy": lp,
            }
        )
    n = len(tracks)
    doc: dict[str, Any] = {
        "schema": f"trackshift.results/{schema}",
        "run_id": f"{preset}-s{seed}-abcd",
        "preset": preset,
        "seed": seed,
        "subtasks": subs,
        "overall": {
            "history": phase(sum(history_sums), train_steps * n, 10 * n, 3 * n),
            "last_policy": phase(sum(last_sums), eval_steps * n, 2 * n),
        },
        "rejected": {},
    }
    if schema >= 2:
        doc["settings"] = [{"index": j, "track": t, "overrides": {}} for j, t in enumerate(tracks)]
        if matrix is not None:
            doc["matrix"] = {
                "rows": [{"policy_version": k, "after_subtask": k - 1} for k in range(n + 1)],
                "reward_per_step": matrix,
                "sum_reward": [[None if v is None else v * eval_steps for v in r] for r in matrix],
                "line_losses": [[0] * n for _ in matrix],
                "eval_steps": eval_steps,
            }
        doc["learning_curve"] = [
            {
                "step": i * train_steps + k * train_steps // 2,
                "subtask": i,
                "policy_version": 10 + 2 * i + k,
                "reward_per_step": 0.1 * i + 0.05 * k,
                "sum_reward": 10.0,
                "steps": 100,
            }
            for i in range(n)
            for k in range(2)
        ]
    if schema >= 3:
        doc["setting_of_column"] = list(range(n))
        doc["matrix_se"] = [[None] * n for _ in range(n + 1)]
        doc["matrix_blocks"] = [[None if matrix is None else [matrix[r][c]] for c in range(n)]
                                for r in range(n + 1)]  # fmt: skip
        doc["train_curve"] = [[[train_steps, 0.1, 3]] for _ in range(n)]
        doc["train_curve_window"] = train_steps
    return doc


def write_run(root: Path, doc: dict[str, Any], traces: bool = False) -> Path:
    """A run directory at ``root``: config.json, results.json, episodes.csv (+ traces)."""
    root.mkdir(parents=True, exist_ok=True)
    n = len(doc["subtasks"])
    cfg = {"experiment": {"run_id": doc["run_id"], "preset": doc["preset"], "seed": doc["seed"]}}
    (root / "config.json").write_text(json.dumps(cfg))
    (root / "results.json").write_text(json.dumps(doc))
    rows = ["subtask,episode,start_step,length,return,end"]
    step = 0
    for i in range(n):
        for e in range(10):
            length = 20 + 7 * e
            rows.append(f"{i},{e},{step},{length},{(e - 3) * 1.5!r},terminated")
            step += length
    (root / "episodes.csv").write_text("\n".join(rows) + "\n")
    if traces:
        (root / "traces").mkdir(exist_ok=True)
        for r in range(n + 1):
            for c in range(n):
                dev = [50.0 + 10 * ((k % 20) - 10) / 10 for k in range(200)]
                dev[57] = None  # line lost once
                trace = {
                    "policy_version": r,
                    "after_subtask": r - 1,
                    "setting": {"track": doc["subtasks"][c]["track"], "overrides": {}},
                    "setting_index": c,
                    "deviation": dev,
                    "actions": [k % 9 for k in range(200)],
                }
                (root / "traces" / f"r{r}-s{c}.json").write_text(json.dumps(trace))
    return root
