"""The report's tables: the paper's history / last-policy table, mean and spread over runs.

Runs are grouped by preset (``results["preset"]``), schedule and learner settings: runs of one
preset that trained different schedules, or with different ``[learner]`` values in their
config.json (a search's settings, the boundary modes), are not averaged together; they form
groups labelled with what tells them apart.
Every cell is the mean over a group's runs and the sample standard deviation (``ddof = 1``); a
group of one run has no standard deviation (shown blank).
"""

from __future__ import annotations

import csv
import dataclasses
import io
import json
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from services.evaluator.transfer import transfer_metrics
from trackshift.report import benchmark
from trackshift.report.convergence import HOLD_STEPS, PhaseHold, run_holds
from trackshift.report.intervals import bootstrap, iqm, probability_of_improvement
from trackshift.report.runs import Run, Skipped

PARTS = (("history", "history"), ("last_policy", "last policy"))


def _fmt(decimals: int) -> Callable[[float], str]:
    return lambda v: f"{v:.{decimals}f}"


# key in results.json, title, how a value prints
PHASE_METRICS: tuple[tuple[str, str, Callable[[float], str]], ...] = (
    ("sum_reward", "Sigma_t: sum of rewards per phase (the paper's tables)", _fmt(1)),
    ("reward_per_step", "Reward per step", _fmt(4)),
    ("mean_episode_return", "Mean episode return (Sigma_t / episodes)", _fmt(2)),
    ("line_losses", "Line losses (terminal steps) per phase", _fmt(1)),
)

TRANSFER_SCALARS = (
    ("final_average", "final average"),
    ("mean_forgetting", "mean forgetting"),
    ("backward_transfer", "backward transfer (BWT)"),
    ("mean_forward_transfer", "forward transfer (FWT)"),
)


@dataclass(frozen=True)
class Stat:
    """Mean and sample standard deviation of one quantity over a group's runs."""

    n: int
    mean: float | None
    std: float | None

    def text(self, fmt: Callable[[float], str]) -> str:
        if self.mean is None:
            return "–"
        if self.std is None:
            return fmt(self.mean)
        return f"{fmt(self.mean)} ± {fmt(self.std)}"


def summarize(values: Sequence[float | None]) -> Stat:
    """Mean and sample standard deviation (n - 1) of the defined values.

    :param values: one value per run; None (undefined for that run) is left out.
    """
    v = np.array([x for x in values if x is not None], dtype=np.float64)
    if v.size == 0:
        return Stat(0, None, None)
    std = float(np.std(v, ddof=1)) if v.size > 1 else None
    return Stat(int(v.size), float(np.mean(v)), std)


def setting_label(index: int, track: str, overrides: dict[str, Any] | None) -> str:
    """``S1 straight`` (+ the overrides, e.g. ``scene=inverted``): a column of the tables."""
    label = f"S{index + 1} {track}"
    if overrides and "mix" in overrides:  # docs/WORLD.md, "Mixed sub-tasks"
        entries = overrides["mix"]
        shown = [", ".join(f"{k}={v}" for k, v in sorted(e.items())) or "default" for e in entries]
        return f"{label} (mix of {'; '.join(shown)} every {overrides.get('mix_period')} steps)"
    if overrides:
        label += " (" + ", ".join(f"{k}={v}" for k, v in sorted(overrides.items())) + ")"
    return label


def schedule_signature(run: Run) -> tuple[tuple[str, str], ...]:
    """What runs must share to be averaged: each sub-task's track and overrides."""
    return tuple(benchmark.settings_of(run))


def schedule_text(signature: tuple[tuple[str, str], ...]) -> str:
    """``straight > zero (scene=inverted)``: a schedule in one line."""
    parts = []
    for track, ov in signature:
        extra = json.loads(ov)
        parts.append(setting_label(0, track, extra).split(" ", 1)[1])
    return " > ".join(parts)


@dataclass
class Group:
    """Runs of one preset on one schedule."""

    label: str
    """What tells it from every other group of the report (the schedule too, when the preset
    ran on more than one)."""
    preset: str
    signature: tuple[tuple[str, str], ...]
    runs: list[Run]
    name: str
    """What tells it from the other groups on its schedule (the label less the schedule): the
    row label of the schedule's own tables and figures."""

    @property
    def columns(self) -> list[str]:
        return [
            setting_label(i, track, json.loads(ov)) for i, (track, ov) in enumerate(self.signature)
        ]

    def phase(self, part: str, column: int | None, metric: str) -> Stat:
        """A cell: sub-task ``column`` (None: overall) of ``part``, over the group's runs."""
        values = [
            (r.results["overall"] if column is None else r.subtasks[column])[part].get(metric)
            for r in self.runs
        ]
        return summarize([None if v is None else float(v) for v in values])

    def transfer_runs(self) -> list[dict[str, Any]]:
        """``transfer_metrics`` of every run whose matrix is complete."""
        out = []
        for r in self.runs:
            grid = r.complete_grid
            if grid is None:
                continue
            metrics = transfer_metrics(grid)
            metrics["loss_before_revisit"] = benchmark.loss_before_revisit(
                grid, benchmark.settings_of(r)
            )
            out.append(metrics)
        return out

    def holds(self) -> list[list[PhaseHold]]:
        """Each run's hold step per phase (runs without ``episodes.csv`` left out)."""
        return [h for h in (run_holds(r) for r in self.runs) if h is not None]

    def matrix_cells(self) -> list[list[Stat]] | None:
        """Each cell of the task x policy matrix (reward per step) over the runs that hold it:
        row 0 the untrained policy, row i the policy frozen after sub-task i; None when no run
        holds a matrix. A cell a run did not evaluate is left out of that cell's statistics."""
        grids = [r.matrix["reward_per_step"] for r in self.runs if r.matrix is not None]
        if not grids:
            return None
        n = len(self.signature)
        return [
            [
                summarize([None if g[i][j] is None else float(g[i][j]) for g in grids])
                for j in range(n)
            ]
            for i in range(n + 1)
        ]

    def mean_matrix(self) -> tuple[np.ndarray, np.ndarray] | None:
        """Cell-wise mean of the runs' reward-per-step matrices, and how many runs each holds."""
        cells = self.matrix_cells()
        if cells is None:
            return None
        mean = np.array([[np.nan if c.mean is None else c.mean for c in row] for row in cells])
        count = np.array([[c.n for c in row] for row in cells], dtype=np.int64)
        return mean, count


ABSENT = "(absent)"
"""A learner field a run's config.json does not hold and whose default is unknown here (a
method's or detector's own key)."""


def _learner_defaults() -> dict[str, str]:
    """Each ``LearnerConfig`` field's default as JSON text: what a run's config.json that does
    not hold the field ran with (a field is added with the behaviour before it as its
    default)."""
    from services.learner.config import LearnerConfig

    out = {}
    for f in dataclasses.fields(LearnerConfig):
        if f.default is not dataclasses.MISSING:
            out[f.name] = json.dumps(f.default, sort_keys=True)
    return out


def learner_settings(run: Run) -> dict[str, str]:
    """The run's resolved ``[learner]`` fields from its config.json, each value as JSON text
    (empty without a config.json)."""
    learner = (run.config or {}).get("learner")
    if not isinstance(learner, dict):
        return {}
    return {str(k): json.dumps(v, sort_keys=True) for k, v in learner.items()}


def _varying(settings: Sequence[dict[str, str]]) -> list[str]:
    """The learner fields with two or more values among runs' ``settings``
    (:func:`learner_settings`; a field only some runs hold, with one value, is not one: an
    older build's runs group with the newer ones)."""
    values: dict[str, set[str]] = {}
    for mine in settings:
        for key, value in mine.items():
            values.setdefault(key, set()).add(value)
    return sorted(k for k, v in values.items() if len(v) > 1)


def _setting(mine: dict[str, str], key: str, defaults: dict[str, str]) -> str:
    """``key``'s value in a run's settings; absent, the field's default (else :data:`ABSENT`)."""
    return mine.get(key, defaults.get(key, ABSENT))


def group_runs(runs: Sequence[Run]) -> list[Group]:
    """Groups by preset, then schedule, then the learner fields whose values differ among the
    preset's runs on that schedule; sorted by preset, runs by seed then run id."""
    by_key: dict[tuple[str, tuple[tuple[str, str], ...]], list[Run]] = {}
    for r in runs:
        by_key.setdefault((r.preset, schedule_signature(r)), []).append(r)
    per_preset: dict[str, int] = {}
    for preset, _ in by_key:
        per_preset[preset] = per_preset.get(preset, 0) + 1
    defaults = _learner_defaults()
    groups = []
    for (preset, sig), members in sorted(by_key.items(), key=lambda kv: (kv[0][0], kv[0][1])):
        on_more = per_preset[preset] > 1
        settings = [learner_settings(r) for r in members]
        varying = _varying(settings)
        variants: dict[tuple[str, ...], list[Run]] = {}
        for r, mine in zip(members, settings, strict=True):
            key = tuple(_setting(mine, k, defaults) for k in varying)
            variants.setdefault(key, []).append(r)
        for values, variant in sorted(variants.items()):
            shown = ", ".join(f"{k}={v}" for k, v in zip(varying, values, strict=True))
            variant.sort(key=lambda r: (r.seed, r.run_id))
            variant_text = f" ({shown})" if shown else ""
            where = f" [{schedule_text(sig)}]" if on_more else ""
            label = f"{preset}{where}{variant_text}"
            groups.append(Group(label, preset, sig, variant, f"{preset}{variant_text}"))
    return groups


# -- writing --------------------------------------------------------------------------------
def _md_table(head: list[str], rows: list[list[str]]) -> list[str]:
    lines = ["| " + " | ".join(head) + " |", "|" + "|".join(" --- " for _ in head) + "|"]
    lines += ["| " + " | ".join(row) + " |" for row in rows]
    return lines


def schedules(groups: Sequence[Group]) -> list[tuple[tuple[tuple[str, str], ...], list[Group]]]:
    """The groups by schedule (each sub-task's track and overrides), in the groups' order."""
    out: dict[tuple[tuple[str, str], ...], list[Group]] = {}
    for g in groups:
        out.setdefault(g.signature, []).append(g)
    return list(out.items())


def csv_rows(groups: Sequence[Group]) -> list[dict[str, Any]]:
    """Every number of the tables in long form: one row per group, quantity and column."""
    rows: list[dict[str, Any]] = []

    def add(g: Group, table: str, part: str, column: str, metric: str, s: Stat) -> None:
        rows.append(
            {
                "group": g.label,
                "preset": g.preset,
                "schedule": schedule_text(g.signature),
                "table": table,
                "part": part,
                "column": column,
                "metric": metric,
                "n": s.n,
                "mean": "" if s.mean is None else repr(s.mean),
                "std": "" if s.std is None else repr(s.std),
            }
        )

    for g in groups:
        cols = g.columns
        for metric, _, _ in PHASE_METRICS:
            for part, _ in PARTS:
                for i, col in enumerate(cols):
                    add(g, "phases", part, col, metric, g.phase(part, i, metric))
                add(g, "phases", part, "overall", metric, g.phase(part, None, metric))
        cells = g.matrix_cells()
        for i, row_stats in enumerate(cells or []):
            for j, col in enumerate(cols):
                add(g, "matrix", matrix_row_label(i), col, "reward_per_step", row_stats[j])
        holds = g.holds()
        for j, col in enumerate(cols if holds else []):
            step, n_held, before = hold_stats(holds, j)
            add(g, "convergence", "history", col, "hold_step", step)
            add(g, "convergence", "history", col, "runs_held", summarize([n_held]))
            add(g, "convergence", "history", col, "line_losses_before_hold", before)
        tr = g.transfer_runs()
        if tr:
            for key, _ in TRANSFER_SCALARS:
                add(g, "transfer", "matrix", "all", key, summarize([t[key] for t in tr]))
            for key in ("forgetting", "forgetting_from_best", "forward_transfer"):
                for j, col in enumerate(cols):
                    add(g, "transfer", "matrix", col, key, summarize([t[key][j] for t in tr]))
    return rows


CSV_FIELDS = ["group", "preset", "schedule", "table", "part", "column", "metric", "n"]
CSV_FIELDS += ["mean", "std"]


def write_csv(groups: Sequence[Group], path: Path) -> None:
    """``tables.csv``: the long form of :func:`csv_rows`.

    :param groups: the grouped runs.
    :param path: where to write.
    """
    buf = io.StringIO()
    writer = csv.DictWriter(buf, fieldnames=CSV_FIELDS, lineterminator="\n")
    writer.writeheader()
    writer.writerows(csv_rows(groups))
    path.write_text(buf.getvalue())


def markdown(
    groups: Sequence[Group], skipped: Sequence[Skipped], figures: Sequence[str] = ()
) -> str:
    """``tables.md``: per schedule, the paper's table for each metric, then transfer, the runs,
    what was skipped and the figures written.

    :param groups: the grouped runs.
    :param skipped: the paths left out, with reasons.
    :param figures: figure files (relative to the report directory).
    """
    n_runs = sum(len(g.runs) for g in groups)
    out = ["# trackshift report", ""]
    out.append(
        f"{n_runs} run(s) in {len(groups)} group(s). Cells: mean ± sample standard deviation "
        "(n - 1) over the group's runs; a single run shows its value alone. Definitions: "
        "docs/METRICS.md."
    )
    for _sig, members in schedules(groups):
        cols = members[0].columns
        out += ["", f"## Schedule: {' > '.join(cols)}"]
        for metric, title, fmt in PHASE_METRICS:
            out += ["", f"### {title}", ""]
            head = ["preset", "runs"]
            for _, part_title in PARTS:
                head += [f"{part_title} {c.split(' ')[0]}" for c in cols] + [
                    f"{part_title} overall"
                ]
            rows = []
            for g in members:
                row = [g.name, str(len(g.runs))]
                for part, _ in PARTS:
                    row += [g.phase(part, i, metric).text(fmt) for i in range(len(cols))]
                    row.append(g.phase(part, None, metric).text(fmt))
                rows.append(row)
            out += _md_table(head, rows)
        out += _transfer_section(members, cols)
        out += _interval_section(members)
        out += _reference_section(members, [r for g in groups for r in g.runs])
        out += _convergence_section(members, cols)
    out += _boundaries_section(groups)
    out += ["", "## Runs", ""]
    rows = []
    for g in groups:
        for r in g.runs:
            notes = "; ".join(r.notes) if r.notes else ""
            rows.append(
                [g.label, str(r.seed), r.run_id, f"/{r.schema_version}", str(r.path), notes]
            )
    out += _md_table(["group", "seed", "run id", "schema", "directory", "notes"], rows)
    out += ["", "## Skipped", ""]
    if skipped:
        out += [f"- `{s.path}`: {s.reason}" for s in skipped]
    else:
        out.append("nothing")
    if figures:
        out += ["", "## Figures", ""]
        out += [f"- [{f}]({f})" for f in figures]
    return "\n".join(out) + "\n"


def _boundaries_section(groups: Sequence[Group]) -> list[str]:
    """Per run whose learner was not told the sub-tasks: the shifts found, each one's delay and
    the false alarms (empty when no run has them)."""
    rows = []
    recognising = any(r.boundaries is not None and r.boundaries.revisits is not None
                      for g in groups for r in g.runs)  # fmt: skip
    for g in groups:
        for r in g.runs:
            b = r.boundaries
            if b is None:
                continue
            found = sum(d is not None for d in b.delays)
            delays = ", ".join("missed" if d is None else f"{d:,}" for d in b.delays)
            rows.append([g.label, str(r.seed), b.mode, b.detector or "–",
                         f"{found}/{len(b.delays)}", delays or "–",
                         f"{b.false_alarms_per_100k:.1f}"])  # fmt: skip
            if recognising:
                returns = b.revisits
                text = "–" if returns is None else ", ".join(f"{t} = {e}" for t, e in returns)
                rows[-1].append(text or "none")
    if not rows:
        return []
    head = ["group", "seed", "boundaries", "detector", "shifts found", "delays (steps)",
            "false alarms / 100k steps"]  # fmt: skip
    if recognising:
        head.append("returns recognised (task = earlier task)")
    intro = ("The learner's own shift decisions against the schedule's true sub-task starts "
             "(docs/METRICS.md, results.json's boundaries).")  # fmt: skip
    return ["", "## Task boundaries", "", intro, "", *_md_table(head, rows)]


def interval_summary(groups: Sequence[Group]) -> str:
    """Per schedule of more than one sub-task, its "Over runs" table (IQM, intervals, the
    difference from and probability of improving on dqn-er): what ``trackshift report``
    prints."""
    out: list[str] = []
    for _sig, members in schedules(groups):
        if len(members[0].signature) < 2 or benchmark.is_multitask(members[0].runs[0]):
            continue  # nothing continual, or a reference
        section = _interval_section(members)
        if section:
            out += ["", f"## Schedule: {' > '.join(members[0].columns)}", *section]
    return "\n".join(out).strip() + "\n" if out else ""


def hold_stats(holds: Sequence[Sequence[PhaseHold]], phase: int) -> tuple[Stat, int, Stat]:
    """Of one phase over runs: the hold step (runs that held), how many held, line losses before.

    :param holds: each run's :class:`PhaseHold` per phase.
    :param phase: the phase, 0-based.
    """
    steps = [h[phase].hold_step for h in holds]
    before = summarize([float(h[phase].losses_before) for h in holds])
    return summarize(steps), len(steps) - steps.count(None), before


def matrix_row_label(row: int) -> str:
    """Row 0 of the task x policy matrix is the untrained policy, row i the one frozen after S_i."""
    return "untrained" if row == 0 else f"after S{row}"


def _cell_errors(run: Run) -> list[float]:
    """The standard errors of a run's evaluated cells (a revisited setting's column copies an
    earlier one: counted once)."""
    grid = run.results.get("matrix_se") or []
    first = run.results.get("setting_of_column") or list(range(len(grid[0]) if grid else 0))
    return [
        float(v)
        for row in grid
        for c, v in enumerate(row)
        if v is not None and c < len(first) and first[c] == c
    ]


def _matrix_tables(members: Sequence[Group], cols: list[str]) -> list[str]:
    out: list[str] = []
    f3 = _fmt(3)
    for g in members:
        cells = g.matrix_cells()
        if cells is None:
            continue
        runs = max(c.n for row in cells for c in row)
        out += ["", f"{g.name}, task x policy matrix (reward per step; runs: {runs}):", ""]
        head = ["policy", *cols]
        rows = [[matrix_row_label(i), *(c.text(f3) for c in row)] for i, row in enumerate(cells)]
        out += _md_table(head, rows)
        errors = [e for r in g.runs for e in _cell_errors(r)]
        if errors:
            median, top = float(np.median(errors)), max(errors)
            out += ["", f"Within one cell (its blocks' standard error): median {median:.4f}, "
                    f"largest {top:.4f} reward per step, over {len(errors)} cells."]  # fmt: skip
    return out


def _convergence_section(members: Sequence[Group], cols: list[str]) -> list[str]:
    out = [
        "",
        f"### Steps to keep the line for {HOLD_STEPS:,} steps, from each phase's onset "
        "(training episodes; phase 1: convergence, later phases: adaptation)",
        "",
    ]
    rows = []
    for g in members:
        holds = g.holds()
        if not holds:
            rows.append([g.name, "0", *["–"] * (2 * len(cols))])
            continue
        steps, befores = [], []
        for j in range(len(cols)):
            step, n_held, before = hold_stats(holds, j)
            text = step.text(_fmt(0))
            if n_held < len(holds):
                text = f"{text} (held in {n_held} of {len(holds)})"
            steps.append(text)
            befores.append(before.text(_fmt(1)))
        rows.append([g.name, str(len(holds)), *steps, *befores])
    head = ["preset", "runs"]
    head += [f"hold step {c.split(' ')[0]}" for c in cols]
    head += [f"line losses before {c.split(' ')[0]}" for c in cols]
    out += _md_table(head, rows)
    out += ["", "Runs without episodes.csv are left out (`runs` counts those that have it)."]
    return out


BASELINE = "dqn-er"
"""The preset the other presets' probability of improvement is against (DQN + ER)."""
INTERVAL_SCORES = (
    ("final_average", "final average", 1.0),
    ("mean_forgetting", "mean forgetting", -1.0),
)
"""Run scores the interval table reports: key in the transfer metrics, title, and the sign
that makes higher better (less forgetting improves)."""
REVISIT_SCORES = (("loss_before_revisit", "loss before revisit", -1.0),)
"""Scores the interval table adds only where a run defines them (a schedule with a revisit)."""


def _iqm_difference(mine: np.ndarray, theirs: np.ndarray) -> float:
    return iqm(mine) - iqm(theirs)


def _interval_section(members: Sequence[Group]) -> list[str]:
    """IQM over runs with a 95% stratified-bootstrap interval of each run score, and the
    probability that a preset improves on :data:`BASELINE` (trackshift/report/intervals.py)."""
    every = INTERVAL_SCORES + REVISIT_SCORES
    scores = {
        # a score a run does not define (no forgetting with one sub-task) is left out
        g.name: {k: [t[k] for t in g.transfer_runs() if t[k] is not None] for k, _, _ in every}
        for g in members
    }
    if not any(v for s in scores.values() for v in s.values()):
        return []
    shown = [
        *INTERVAL_SCORES,
        *(x for x in REVISIT_SCORES if any(s[x[0]] for s in scores.values())),
    ]
    base = next((g.name for g in members if g.preset == BASELINE), None)
    out = ["", "### Over runs: interquartile mean [95% interval]", ""]
    out.append(
        "IQM of the runs' scores with a 95% percentile interval from 2,000 bootstrap resamples "
        "of the runs (seeded; Agarwal et al. 2021)"
        + (
            f"; minus {BASELINE}: the preset's IQM minus {BASELINE}'s, its interval from "
            f"resampling both; P(improves on {BASELINE}): the probability that a run of the "
            f"preset scores better than a run of {BASELINE} (less forgetting, or loss before "
            "a revisit, is better), with its interval."
            if base is not None
            else "."
        )
    )
    out.append("")
    head = ["preset", "runs"]
    for _, title, _ in shown:
        head.append(f"{title} IQM")
        if base is not None:
            head += [f"{title} minus {BASELINE}", f"{title} P(improves on {BASELINE})"]
    rows = []
    for g in members:
        s = scores[g.name]
        row = [g.name, str(len(s[INTERVAL_SCORES[0][0]]))]
        for key, _, sign in shown:
            values = s[key]
            row.append(bootstrap(iqm, values).text(4) if values else "–")
            if base is None:
                continue
            theirs = scores[base][key]
            if g.name == base or not values or not theirs:
                row += ["–", "–"]
            else:
                row.append(bootstrap(_iqm_difference, values, theirs).text(4))
                mine = [sign * v for v in values]
                row.append(
                    bootstrap(probability_of_improvement, mine, [sign * v for v in theirs]).text(2)
                )
        rows.append(row)
    return out + _md_table(head, rows)


def _transfer_section(members: Sequence[Group], cols: list[str]) -> list[str]:
    out = ["", "### Forgetting and transfer (task x policy matrix, reward per step)", ""]
    with_data = [(g, g.transfer_runs()) for g in members]
    if not any(tr for _, tr in with_data):
        out.append(
            "No run of this schedule has a complete task x policy matrix (schema /2 with "
            "every cell evaluated): no forgetting or transfer to report."
        )
        return out + _matrix_tables(members, cols)
    f4 = _fmt(4)
    head = ["preset", "runs", *(title for _, title in TRANSFER_SCALARS)]
    head += [f"forgetting {c.split(' ')[0]}" for c in cols[:-1]]
    # beside it, from the best earlier policy: a first policy that later sub-tasks repaired
    # makes the plain forgetting negative even when the repair is lost again
    head += [f"forgetting from best {c.split(' ')[0]}" for c in cols[:-1]]
    head += [f"forward transfer {c.split(' ')[0]}" for c in cols[1:]]
    rows = []
    for g, tr in with_data:
        if not tr:
            rows.append([g.name, "0", *["–"] * (len(head) - 2)])
            continue
        row = [g.name, str(len(tr))]
        row += [summarize([t[k] for t in tr]).text(f4) for k, _ in TRANSFER_SCALARS]
        for key in ("forgetting", "forgetting_from_best"):
            row += [summarize([t[key][j] for t in tr]).text(f4) for j in range(len(cols) - 1)]
        row += [
            summarize([t["forward_transfer"][j] for t in tr]).text(f4) for j in range(1, len(cols))
        ]
        rows.append(row)
    return out + _md_table(head, rows) + _matrix_tables(members, cols)


def _reference_section(members: Sequence[Group], every_run: Sequence[Run]) -> list[str]:
    """Continual World's forward transfer and the revisits' recovery, against the single-task
    and multi-task references the report holds (trackshift/report/benchmark.py); nothing when
    the schedule has one sub-task or no reference is in the report."""
    schedule = list(members[0].signature)
    if len(schedule) < 2 or benchmark.is_multitask(members[0].runs[0]):
        return []  # nothing continual, or a reference itself
    refs = benchmark.references(every_run, schedule)
    if not refs.single_auc and not refs.multitask_final:
        return []
    f3 = _fmt(3)
    out = ["", "### Against references (Continual World's metrics)", ""]
    out.append(
        "Single-task reference: a run of one sub-task on the setting (area = its training "
        "reward per step); multi-task reference: the policy after a sub-task that interleaves "
        f"the settings. Forward transfer (auc - auc_ref) / ({benchmark.TOP} - auc_ref) per "
        f"sub-task, averaged over the run's sub-tasks; recovery: training steps into a revisit "
        f"until a window reaches {benchmark.RECOVERY:.0%} of the earlier visits' best "
        "(docs/METRICS.md)."
    )
    out.append("")
    rows = []
    for track, ov in dict.fromkeys(schedule):
        label = setting_label(0, track, json.loads(ov)).split(" ", 1)[1]
        key = (track, ov)
        single_n = refs.single_runs.get(key, 0)
        rows.append(
            [
                label,
                str(single_n),
                f3(refs.single_auc[key]) if key in refs.single_auc else "–",
                f3(refs.single_final[key]) if key in refs.single_final else "–",
                f3(refs.multitask_final[key]) if key in refs.multitask_final else "–",
            ]
        )
    head = ["setting", "single-task runs", "single-task area", "single-task final"]
    head.append(f"multi-task final ({refs.multitask_runs} runs)")
    out += _md_table(head, rows)
    out.append("")
    rows = []
    for g in members:
        scores = [benchmark.run_scores(r, refs) for r in g.runs]
        ft = benchmark.finite([s["mean_forward_transfer"] for s in scores])
        flags = [f for s in scores for f in s["recovered"] if f is not None]
        steps = benchmark.finite([s["mean_recovery"] for s in scores])
        rows.append(
            [
                g.name,
                str(len(g.runs)),
                bootstrap(iqm, ft).text(3) if ft else "–",
                f"{sum(flags)} of {len(flags)}" if flags else "–",
                f"{np.median(steps):.0f}" if steps else "–",
            ]
        )
    head = ["preset", "runs", "forward transfer IQM [95%]", "revisits recovered"]
    return out + _md_table([*head, "median steps to recover"], rows)
