"""Which settings are real shifts (docs/WORLD.md, "Real shifts").

For every candidate setting X, dqn-er trains on X alone (straight track, ``--steps`` steps, the
benchmark's phase length) and the policy frozen after it is benchmarked on every candidate. The
schedule is X for ``--steps`` steps, then one one-step phase per candidate: those phases exist
only so that the evaluator's matrix has a column per candidate. The row read is row 1, the policy
frozen after X, which no one-step phase has touched yet. Run from the repository root::

    .venv/bin/python experiments/benchmark/shifts.py run [--out runs/shifts] [--seeds 2]
    .venv/bin/python experiments/benchmark/shifts.py table [--out runs/shifts]

``run`` is resumable (finished runs are skipped); ``table`` prints the markdown table of
docs/WORLD.md and writes ``results/shifts/shifts.json``; ``run.py collect --out runs/shifts
--dest results/shifts`` copies the runs' small files beside it (apart from results/benchmark, so
that a report of the benchmark does not take the probes for arms).
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
from pathlib import Path
from typing import Any

from toml_text import toml_value

CANDIDATES: dict[str, dict[str, Any]] = {
    "default": {},
    "blue_grey": {"scene": "blue_grey"},
    "red_beige": {"scene": "red_beige"},
    "inverted": {"scene": "inverted"},
    "weak_right": {"motor_gains": [1.0, 0.5]},
    "crossed": {"crossed_wheels": True},
    "crossed_inverted": {"crossed_wheels": True, "scene": "inverted"},
    "latency3": {"latency_steps": 3},
}
"""Candidate settings of the straight track: name -> world overrides."""


def experiment_file(name: str, steps: int, eval_steps: int) -> str:
    """The experiment document of candidate ``name``'s probe."""
    phases = [(name, steps)] + [(other, 1) for other in CANDIDATES]
    rows = ",\n".join(
        f'  {{ track = "straight", steps = {n}, overrides = {toml_value(CANDIDATES[c])} }}'
        for c, n in phases
    )
    return (
        f'[experiment]\nschedule = "probe"\neval_steps = {eval_steps}\n\n'
        f"[evaluator]\nrecord = false\ncurve_steps = 1000\n\n"
        # As the probes first ran: no periodic snapshots, so no learning-curve evaluations.
        f"[learner]\nsnapshot_period = 0\n\n"
        f"[schedules.probe]\nsubtasks = [\n{rows},\n]\n"
    )


def run(out: Path, seeds: int, steps: int, eval_steps: int, jobs: int) -> None:
    out.mkdir(parents=True, exist_ok=True)
    for name in CANDIDATES:
        config = out / f"{name}.toml"
        config.write_text(experiment_file(name, steps, eval_steps))
        cmd = [sys.executable, "-m", "trackshift", "sweep", "--presets", "dqn-er"]
        cmd += ["--num-seeds", str(seeds), "--jobs", str(jobs), "--out", str(out / name)]
        cmd += ["--config", str(config), "--transport", "inproc", "--no-report", "--quiet"]
        print(" ".join(cmd), flush=True)
        subprocess.run(cmd, check=True)


def table(out: Path, dest: Path | None) -> None:
    names = list(CANDIDATES)
    runs: dict[str, list[list[float]]] = {}
    for name in names:
        rows = []
        for path in sorted((out / name / "dqn-er").glob("seed*/results.json")):
            doc = json.loads(path.read_text())
            row = doc["matrix"]["reward_per_step"][1]  # the policy frozen after X, on every column
            rows.append([float(v) for v in row[1:]])  # column 0 is X itself again
        runs[name] = rows
    header = "| trained on \\ run on | " + " | ".join(names) + " | loss on the worst |"
    lines = [header, "| --- " * (len(names) + 2) + "|"]
    data: dict[str, Any] = {"candidates": CANDIDATES, "seeds": {}, "mean": {}}
    for name in names:
        rows = runs[name]
        if not rows:
            continue
        mean = [sum(r[j] for r in rows) / len(rows) for j in range(len(names))]
        own = mean[names.index(name)]
        cells = []
        for j, other in enumerate(names):
            cell = f"{mean[j]:.3f}"
            if other != name and own - mean[j] >= 0.1:
                cell = f"**{cell}**"
            cells.append(cell)
        worst = max(own - m for m in mean)
        lines.append(f"| {name} ({len(rows)}) | " + " | ".join(cells) + f" | {worst:.3f} |")
        data["seeds"][name] = rows
        data["mean"][name] = mean
    print("\n".join(lines))
    if dest is not None:
        dest.parent.mkdir(parents=True, exist_ok=True)
        dest.write_text(json.dumps(data, indent=1) + "\n")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("what", choices=("run", "table"))
    parser.add_argument("--out", type=Path, default=Path("runs/shifts"))
    parser.add_argument("--seeds", type=int, default=2)
    parser.add_argument("--steps", type=int, default=10_000)
    parser.add_argument("--eval-steps", type=int, default=2_000)
    parser.add_argument("--jobs", type=int, default=2)
    parser.add_argument("--json", type=Path, default=Path("results/shifts/shifts.json"))
    args = parser.parse_args()
    if args.what == "run":
        run(args.out, args.seeds, args.steps, args.eval_steps, args.jobs)
    else:
        table(args.out, args.json)


if __name__ == "__main__":
    main()
