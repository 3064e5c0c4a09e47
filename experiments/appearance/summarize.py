"""Per-seed forgetting on the `appearance` schedule (docs/RESULTS.md, "Scene shifts").

`trackshift report` gives each method's matrix and forgetting as mean ± sd over seeds; a
continual-learning claim also needs the seeds one by one, and what the forgetting costs in line
losses. This reads ``<dir>/<preset>/seed*/results.json`` (the layout collect.sh leaves) and prints,
per run, the forgetting of each earlier scene (docs/METRICS.md: the reward per step of the policy
frozen at that scene's end, minus the final policy's, on that scene), the forgetting from the best
earlier policy (`forgetting_from_best`: it counts a repair of a weak first policy that is lost
again), and the line losses on that scene in the evaluation steps of the policy frozen at its end
and of the final policy.

    .venv/bin/python experiments/appearance/summarize.py results/appearance [--json]
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

PRESETS = ("dqn-er", "ddqn-er", "dqn-agem", "dqn-gem", "dqn-nsr")
"""The deep presets compared, in the order RESULTS.md lists them; others follow by name."""


def run_row(results: dict[str, Any]) -> dict[str, Any]:
    """One run's forgetting and line losses per earlier sub-task (all but the last)."""
    matrix = results["matrix"]
    losses = matrix["line_losses"]  # rows: untrained, after S1, ...; columns: sub-tasks
    transfer = results["transfer"]
    n = len(results["settings"])
    return {
        "seed": results["seed"],
        "mean_forgetting": transfer["mean_forgetting"],
        "forgetting": transfer["forgetting"][: n - 1],
        "forgetting_from_best": transfer["forgetting_from_best"][: n - 1],
        "line_losses_fresh": [losses[j + 1][j] for j in range(n - 1)],
        "line_losses_final": [losses[n][j] for j in range(n - 1)],
    }


def collect(root: Path) -> dict[str, list[dict[str, Any]]]:
    """preset -> one row per finished run, by seed."""
    rows: dict[str, list[dict[str, Any]]] = {}
    for f in root.glob("*/seed*/results.json"):
        rows.setdefault(f.parent.parent.name, []).append(run_row(json.loads(f.read_text())))
    order = [p for p in PRESETS if p in rows] + sorted(set(rows) - set(PRESETS))
    return {p: sorted(rows[p], key=lambda r: r["seed"]) for p in order}


def markdown(table: dict[str, list[dict[str, Any]]]) -> str:
    lines = [
        "| method | seed | mean forgetting | forgetting S1 | S2 | from best S1 "
        "| line losses on S1: after S1 -> final | on S2: after S2 -> final |",
        "| --- | --- | --- | --- | --- | --- | --- | --- |",
    ]
    for preset, rows in table.items():
        for r in rows:
            f1, f2 = r["forgetting"][:2]
            # S2's best earlier policy is the one frozen after it: from best = plain there
            g1 = r["forgetting_from_best"][0]
            (a1, a2), (b1, b2) = r["line_losses_fresh"][:2], r["line_losses_final"][:2]
            lines.append(
                f"| {preset} | {r['seed']} | {r['mean_forgetting']:.3f} | {f1:.3f} | {f2:.3f} "
                f"| {g1:.3f} | {a1} -> {b1} | {a2} -> {b2} |"
            )
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("root", type=Path, help="directory of <preset>/seed<k>/results.json")
    parser.add_argument("--json", action="store_true", help="print JSON instead of Markdown")
    args = parser.parse_args(argv)
    if not args.root.is_dir():
        parser.error(f"{args.root} is not a directory")
    table = collect(args.root)
    if not table:
        parser.error(f"no <preset>/seed*/results.json under {args.root}")
    print(json.dumps(table, indent=2) if args.json else markdown(table))
    return 0


if __name__ == "__main__":
    sys.exit(main())
