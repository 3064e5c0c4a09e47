"""The task-free comparison's tables (run.py summary): per schedule, each arm's final average
and mean forgetting under each boundary mode (IQM over seeds with a 95% stratified-bootstrap
interval, as ``trackshift report`` gives them), the probability that each mode improves on
``announced``, and what the detector found. Every results.json is read and checked as data by
the report's loader."""

from __future__ import annotations

import statistics
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from trackshift.report.benchmark import loss_before_revisit, settings_of
from trackshift.report.intervals import Interval, bootstrap, iqm, probability_of_improvement
from trackshift.report.runs import Run, RunError, load_run

METRICS = ("final_average", "mean_forgetting")
REVISIT_METRIC = "loss_before_revisit"
"""Added on a schedule whose runs revisit a setting (docs/METRICS.md, "loss before the
revisit"): on ``revisit`` the end-of-run forgetting is read after the second pass retrains."""


def run_dirs(
    dest: Path, benchmark: Path, schedule: str, mode: str, arm: str, seeds: int
) -> list[Path]:
    """Where a cell's runs are: the benchmark's for announced ``revisit``, else ``dest``'s."""
    root = (
        benchmark / "arms"
        if (schedule, mode) == ("revisit", "announced")
        else dest / schedule / mode
    )
    return [root / arm / f"seed{k}" for k in range(1, seeds + 1)]


def mode_of(learner: Any) -> str | None:
    """The boundary mode a run's resolved ``[learner]`` says (``run.py``'s modes: announced
    when the field predates it, recognised for detected with ``recognise``), None if it is not
    a mapping."""
    if not isinstance(learner, dict):
        return None
    mode = learner.get("boundaries", "announced")
    return "recognised" if mode == "detected" and learner.get("recognise") is True else mode


def load_cell(dirs: Sequence[Path], arm: str, mode: str) -> tuple[list[Run], list[str], list[str]]:
    """The finished runs of ``arm`` under ``mode`` among ``dirs``; a line per one not in yet
    (not started, unfinished or malformed), and a line per one filed here that is another
    preset's or mode's run (left out)."""
    runs, missing, misfiled = [], [], []
    for d in dirs:
        if not d.exists():
            missing.append(f"{d}: not run yet")
            continue
        try:
            run = load_run(d)
        except RunError as exc:
            missing.append(f"{d}: {exc}")
            continue
        got = mode_of((run.config or {}).get("learner"))
        if run.preset != arm or got != mode:
            misfiled.append(
                f"{d}: a run of {run.preset} with boundaries {got}, filed as {arm} {mode}"
            )
            continue
        runs.append(run)
    return runs, missing, misfiled


def score(runs: Sequence[Run], metric: str) -> list[float]:
    """Each run's ``metric``: results.json's ``transfer``, or the loss before a revisit from its
    matrix (runs that define none left out)."""
    if metric != REVISIT_METRIC:
        return [float(r.results["transfer"][metric]) for r in runs]
    found = []
    for r in runs:
        grid = r.complete_grid
        if grid is None:
            continue
        loss = loss_before_revisit(grid, settings_of(r))
        if loss is not None:
            found.append(loss)
    return found


def interval(values: Sequence[float]) -> str:
    if not values:
        return "-"
    if len(values) == 1:
        return f"{values[0]:.3f} (1 run)"
    found: Interval = bootstrap(iqm, values)
    return f"{found.text()} ({found.runs})"


def improvement(x: Sequence[float], y: Sequence[float]) -> str:
    if len(x) < 2 or len(y) < 2:
        return "-"
    return bootstrap(probability_of_improvement, x, y).text(2)


def detections(runs: Sequence[Run]) -> str:
    """Shifts found of all, the median delay, false alarms per 100k steps (mean over runs)."""
    found = [r.boundaries for r in runs if r.boundaries is not None]
    if not found:
        return "-"
    delays = [d for b in found for d in b.delays]
    hits = [d for d in delays if d is not None]
    median = f"{statistics.median(hits):,.0f}" if hits else "-"
    alarms = statistics.mean(b.false_alarms_per_100k for b in found)
    found_text = f"{len(hits)}/{len(delays)} found, median delay {median}"
    return f"{found_text}, {alarms:.1f} false alarms per 100k"


def print_summary(
    dest: Path,
    benchmark: Path,
    arms: Sequence[str],
    schedules: Sequence[str],
    modes: Sequence[str],
    seeds: int,
) -> int:
    """Print the tables (Markdown); 0, or 1 when no run at all is in."""
    total = 0
    for schedule in schedules:
        print(f"\n### `{schedule}`\n")
        notes: list[str] = []
        misfiled: list[str] = []
        by_arm: dict[str, dict[str, list[Run]]] = {}
        for arm in arms:
            cells = by_arm.setdefault(arm, {})
            for mode in modes:
                dirs = run_dirs(dest, benchmark, schedule, mode, arm, seeds)
                runs, missing, wrong = load_cell(dirs, arm, mode)
                cells[mode] = runs
                total += len(runs)
                notes += missing
                misfiled += wrong
        loaded = [r for cells in by_arm.values() for runs in cells.values() for r in runs]
        metrics = METRICS + ((REVISIT_METRIC,) if score(loaded, REVISIT_METRIC) else ())
        head = [f"{m} {metric.replace('_', ' ')}" for metric in metrics for m in modes]
        head += [f"P({m} > announced), final average" for m in modes if m != "announced"]
        print("| arm | " + " | ".join(head) + " | detected: shifts |")
        print("|" + " --- |" * (len(head) + 2))
        for arm, cells in by_arm.items():
            row = [interval(score(cells[m], metric)) for metric in metrics for m in modes]
            base = score(cells["announced"], "final_average")
            row += [
                improvement(score(cells[m], "final_average"), base)
                for m in modes
                if m != "announced"
            ]
            row.append(detections(cells.get("detected", [])))
            print(f"| `{arm}` | " + " | ".join(row) + " |")
        if notes:
            print(f"\n{len(notes)} runs not in yet (first: {notes[0]})")
        for line in misfiled:
            print(f"left out: {line}")
    return 0 if total else 1
