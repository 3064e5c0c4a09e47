"""Rank the variants of the reduced-scale hyper-parameter search (docs/RESULTS.md, "Tuning").

Reads ``<search dir>/<preset>/<variant>/<preset>/seed*/results.json`` (the layout run_er.sh and
run_cl.sh leave) and prints, per preset, each variant's reward per step over the whole run: the
training history, the frozen policies' last-policy evaluations, the final matrix row's average and
the mean forgetting. Variants are ranked by last-policy reward per step, the paper's "last policy".

    .venv/bin/python experiments/search/summarize.py runs/search [--json]
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
from pathlib import Path
from typing import Any


def collect(root: Path) -> dict[str, list[dict[str, Any]]]:
    """preset -> one row per variant (mean over its seeds), best first."""
    table: dict[str, list[dict[str, Any]]] = {}
    for preset_dir in sorted(p for p in root.iterdir() if p.is_dir()):
        rows = []
        for variant in sorted(p for p in preset_dir.iterdir() if p.is_dir()):
            files = sorted(variant.glob(f"{preset_dir.name}/seed*/results.json"))
            runs = [json.loads(f.read_text()) for f in files]
            if not runs:
                continue

            def mean(get: Any, runs: list[dict[str, Any]] = runs) -> float:
                return round(statistics.fmean(get(r) for r in runs), 4)

            rows.append(
                {
                    "variant": variant.name,
                    "seeds": [r["seed"] for r in runs],
                    "history_reward_per_step": mean(
                        lambda r: r["overall"]["history"]["reward_per_step"]
                    ),
                    "last_policy_reward_per_step": mean(
                        lambda r: r["overall"]["last_policy"]["reward_per_step"]
                    ),
                    "final_average": mean(lambda r: r["transfer"]["final_average"]),
                    "mean_forgetting": mean(lambda r: r["transfer"]["mean_forgetting"]),
                    "train_steps_per_s": mean(lambda r: r["timing"]["train_steps_per_s"]),
                }
            )
        rows.sort(key=lambda row: -row["last_policy_reward_per_step"])
        if rows:
            table[preset_dir.name] = rows
    return table


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("root", type=Path, help="the search directory (e.g. runs/search)")
    p.add_argument("--json", action="store_true", help="print JSON instead of a table")
    args = p.parse_args(argv)
    if not args.root.is_dir():
        p.error(f"{args.root}: not a directory")
    table = collect(args.root)
    if args.json:
        print(json.dumps(table, indent=1))
        return 0
    head = ("preset", "variant", "history r/step", "last policy r/step", "final avg", "forgetting")
    print("| " + " | ".join((*head, "steps/s")) + " |")
    print("| --- " * (len(head) + 1) + "|")
    for preset, rows in table.items():
        for row in rows:
            print(
                f"| {preset} | {row['variant']} | {row['history_reward_per_step']:.3f} | "
                f"{row['last_policy_reward_per_step']:.3f} | {row['final_average']:.3f} | "
                f"{row['mean_forgetting']:.3f} | {row['train_steps_per_s']:.0f} |"
            )
    return 0


if __name__ == "__main__":
    sys.exit(main())
