"""The report's figures (PNG, matplotlib's Agg canvas; no display, no pyplot global state).

Per run: every Sigma_e with sub-task boundaries (the paper's "score" figure), and the deviation
over the first evaluation steps of each trace. Per group of runs: action frequencies of the
frozen policies, the task x policy matrix as a heat map, and the learning curves. Per schedule:
the performance profile of the runs' final averages (Agarwal et al. 2021). A figure is made only
from what the runs hold; what is left out is returned as a note saying why.
"""

from __future__ import annotations

import re
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from matplotlib.figure import Figure
from matplotlib.patches import Patch

from protocol.actions import ACTION_GROUPS, N_ACTIONS
from protocol.messages import IMAGE_WIDTH
from trackshift.report.benchmark import is_multitask
from trackshift.report.intervals import performance_profile, profile_band
from trackshift.report.runs import Run
from trackshift.report.tables import Group, schedule_text, schedules

GROUP_COLOURS = {"straight": "#8c8c8c", "left": "#f28e2b", "right": "#4e79a7"}
"""The paper's colours: straight grey, left orange, right blue."""

RUNNING_WINDOW = 50
"""Episodes in the running average that colours the score figure."""

DPI = 100


@dataclass
class FigureLog:
    """Figures written (relative to the report directory) and figures left out, with reasons."""

    written: list[str] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)


def slug(text: str) -> str:
    """A file-name-safe form of a label or run id."""
    return re.sub(r"[^A-Za-z0-9._-]+", "_", text).strip("_") or "x"


def _save(fig: Figure, out_dir: Path, rel: str, log: FigureLog) -> None:
    path = out_dir / rel
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=DPI)
    log.written.append(rel)


def running_mean(values: Sequence[float] | np.ndarray, window: int = RUNNING_WINDOW) -> np.ndarray:
    """Causal running mean: point i averages the last ``window`` values up to i.

    :param values: the series.
    :param window: how many values each mean covers (fewer at the start).
    """
    v = np.asarray(values, dtype=np.float64)
    if v.size == 0:
        return v
    c = np.concatenate([[0.0], np.cumsum(v)])
    idx = np.arange(1, v.size + 1)
    lo = np.maximum(0, idx - window)
    out: np.ndarray = (c[idx] - c[lo]) / (idx - lo)
    return out


# -- per run --------------------------------------------------------------------------------
def score_figure(run: Run, out_dir: Path, rel: str, log: FigureLog) -> None:
    """Every Sigma_e in order; size by episode length, colour by running average."""
    eps = run.episodes
    if not eps:
        log.notes.append(
            f"score figure of {run.run_id}: no episodes (episodes.csv absent or empty)"
        )
        return
    returns = np.array([e.episode_return for e in eps])
    lengths = np.array([e.length for e in eps], dtype=np.float64)
    avg = running_mean(returns)
    x = np.arange(1, len(eps) + 1)
    fig = Figure(figsize=(10, 4.5))
    ax = fig.add_subplot()
    sizes = 4.0 + 60.0 * lengths / max(float(lengths.max()), 1.0)
    sc = ax.scatter(x, returns, s=sizes, c=avg, cmap="viridis", alpha=0.8, linewidths=0)
    fig.colorbar(sc, ax=ax, label=f"running average of Sigma_e ({RUNNING_WINDOW} episodes)")
    for i in range(1, len(eps)):
        if eps[i].subtask != eps[i - 1].subtask:
            ax.axvline(x[i] - 0.5, color="black", linestyle="--", linewidth=1)
    names = {i: s["track"] for i, s in enumerate(run.subtasks)}
    starts = [0] + [i for i in range(1, len(eps)) if eps[i].subtask != eps[i - 1].subtask]
    for start in starts:
        label = f"S{eps[start].subtask + 1} {names.get(eps[start].subtask, '')}"
        ax.annotate(
            label,
            (x[start], 1.0),
            xycoords=("data", "axes fraction"),
            xytext=(3, -12),
            textcoords="offset points",
            fontsize=8,
        )
    ax.set_xlabel("training episode")
    ax.set_ylabel("Sigma_e (episode return)")
    ax.set_title(f"{run.preset} seed {run.seed}: every Sigma_e (size: episode length)")
    fig.tight_layout()
    _save(fig, out_dir, rel, log)


def deviation_figure(run: Run, out_dir: Path, rel: str, log: FigureLog) -> None:
    """Normalised deviation (d - W/2)/(W/2) per trace: rows policies, columns settings."""
    if not run.traces:
        why = "schema /1 writes no traces" if run.schema_version < 2 else "no traces/ in the run"
        log.notes.append(f"deviation figure of {run.run_id}: {why}")
        return
    rows = sorted({t.after_subtask for t in run.traces})
    cols = sorted({t.setting_index for t in run.traces})
    fig = Figure(figsize=(3.6 * len(cols) + 1, 1.7 * len(rows) + 1))
    axes = fig.subplots(len(rows), len(cols), squeeze=False, sharex=True, sharey=True)
    half = IMAGE_WIDTH / 2
    labels = {i: s["track"] for i, s in enumerate(run.subtasks)}
    for t in run.traces:
        ax = axes[rows.index(t.after_subtask)][cols.index(t.setting_index)]
        dev = np.array([np.nan if d is None else (d - half) / half for d in t.deviation])
        ax.plot(np.arange(dev.size), dev, linewidth=0.8, color="#4e79a7")
        lost = np.flatnonzero(np.isnan(dev))
        if lost.size:
            ax.plot(lost, np.full(lost.size, 1.05), "|", color="#e15759", markersize=4)
    for i, r in enumerate(rows):
        who = "before training (v0)" if r < 0 else f"after S{r + 1}"
        axes[i][0].set_ylabel(who, fontsize=8)
    for j, c in enumerate(cols):
        axes[0][j].set_title(f"on S{c + 1} {labels.get(c, '')}", fontsize=9)
        axes[-1][j].set_xlabel("evaluation frame")
    for ax in axes.flat:
        ax.set_ylim(-1.1, 1.15)
        ax.axhline(0.0, color="grey", linewidth=0.5)
    fig.suptitle(
        f"{run.preset} seed {run.seed}: deviation (d - W/2)/(W/2) over the first evaluation "
        "steps; red ticks: line lost",
        fontsize=10,
    )
    fig.tight_layout()
    _save(fig, out_dir, rel, log)


# -- per group ------------------------------------------------------------------------------
def actions_figure(group: Group, out_dir: Path, rel: str, log: FigureLog) -> None:
    """Action frequencies of each sub-task's frozen policy on its own setting (mean over runs)."""
    cols = group.columns
    freqs: list[list[np.ndarray]] = [[] for _ in cols]
    for r in group.runs:
        for i, s in enumerate(r.subtasks):
            counts = s["last_policy"].get("action_counts")
            if counts and sum(counts) > 0:
                freqs[i].append(np.asarray(counts, dtype=np.float64) / sum(counts))
    if not any(freqs):
        log.notes.append(f"action figure of {group.label}: no action counts in the runs")
        return
    fig = Figure(figsize=(3.4 * len(cols) + 0.6, 3.4))
    axes = fig.subplots(1, len(cols), squeeze=False, sharey=True)[0]
    colours = [GROUP_COLOURS[g] for g in ACTION_GROUPS]
    for ax, col, f in zip(axes, cols, freqs, strict=True):
        if f:
            arr = np.stack(f)
            err = arr.std(axis=0, ddof=1) if len(f) > 1 else None
            ax.bar(range(N_ACTIONS), arr.mean(axis=0), color=colours, yerr=err, capsize=2)
        ax.set_title(f"{col} (runs: {len(f)})", fontsize=9)
        ax.set_xticks(range(N_ACTIONS), [str(a + 1) for a in range(N_ACTIONS)])
        ax.set_xlabel("action (the paper's numbering)", fontsize=8)
    handles = [Patch(color=c, label=g) for g, c in GROUP_COLOURS.items()]
    axes[-1].legend(handles=handles, fontsize=7)
    axes[0].set_ylabel("frequency")
    fig.suptitle(
        f"{group.label}: actions of the policy frozen after each sub-task, on its own setting "
        "(grey straight, orange left, blue right)",
        fontsize=9,
    )
    fig.tight_layout()
    _save(fig, out_dir, rel, log)


def matrix_figure(group: Group, out_dir: Path, rel: str, log: FigureLog) -> None:
    """The mean task x policy matrix (reward per step) as an annotated heat map."""
    mm = group.mean_matrix()
    if mm is None:
        log.notes.append(
            f"matrix heat map of {group.label}: no run holds a task x policy matrix "
            "(schema /1, or the matrix was not evaluated)"
        )
        return
    mean, count = mm
    n = mean.shape[1]
    fig = Figure(figsize=(2.2 * n + 3, 0.8 * (n + 1) + 2))
    ax = fig.add_subplot()
    masked = np.ma.masked_invalid(mean)
    im = ax.imshow(masked, cmap="viridis", aspect="auto")
    lo, hi = im.get_clim()
    fig.colorbar(im, ax=ax, label="reward per step (mean over runs)")
    for i in range(n + 1):
        for j in range(n):
            text = "n/a" if count[i, j] == 0 else f"{mean[i, j]:.3f}"
            # dark text on the bright (yellow) end of viridis, white elsewhere
            bright = count[i, j] > 0 and (mean[i, j] - lo) > 0.6 * (hi - lo)
            ax.text(j, i, text, ha="center", va="center", color="black" if bright else "white")
    ax.set_xticks(range(n), group.columns, fontsize=8)
    ax.set_yticks(range(n + 1), ["v0 (untrained)"] + [f"after S{k + 1}" for k in range(n)])
    ax.set_xlabel("evaluated on")
    ax.set_ylabel("policy")
    ax.set_title(f"{group.label}: task x policy matrix (runs: {int(count.max())})", fontsize=10)
    fig.tight_layout()
    _save(fig, out_dir, rel, log)


def _curve_xy(run: Run) -> tuple[np.ndarray, np.ndarray, list[float]]:
    """Learning-curve points on one training-step axis, and the sub-task boundaries."""
    pts = sorted(run.learning_curve, key=lambda p: (int(p["subtask"]), int(p["step"])))
    train = [int(s.get("train_steps", 0)) for s in run.subtasks]
    offsets = np.concatenate([[0], np.cumsum(train)]).astype(np.float64)
    steps = [float(p["step"]) for p in pts]
    subs = [int(p["subtask"]) for p in pts]
    # The evaluator reports the learner's step; if it restarts per sub-task, lay phases end to end.
    restarts = any(subs[i] > subs[i - 1] and steps[i] < steps[i - 1] for i in range(1, len(pts)))
    x = np.array([s + (offsets[k] if restarts else 0.0) for s, k in zip(steps, subs, strict=True)])
    y = np.array([float(p["reward_per_step"]) for p in pts])
    return x, y, [float(b) for b in offsets[1:-1]]


def learning_curve_figure(group: Group, out_dir: Path, rel: str, log: FigureLog) -> None:
    """Reward per step of periodic greedy evaluations on the current sub-task, per run."""
    runs = [r for r in group.runs if r.learning_curve]
    if not runs:
        log.notes.append(
            f"learning curves of {group.label}: no run holds a learning curve (schema /1, "
            "or periodic evaluation was off)"
        )
        return
    fig = Figure(figsize=(9, 4))
    ax = fig.add_subplot()
    bounds: list[float] = []
    for r in runs:
        x, y, bounds = _curve_xy(r)
        ax.plot(x, y, marker=".", linewidth=1, label=f"seed {r.seed}")
    for b in bounds:
        ax.axvline(b, color="black", linestyle="--", linewidth=1)
    ax.set_xlabel("training step")
    ax.set_ylabel("greedy reward per step")
    ax.set_title(f"{group.label}: learning curves on the current sub-task's setting", fontsize=10)
    ax.legend(fontsize=7)
    fig.tight_layout()
    _save(fig, out_dir, rel, log)


def profile_figure(members: Sequence[Group], out_dir: Path, rel: str, log: FigureLog) -> None:
    """Performance profiles of one schedule's presets: the fraction of runs whose final average
    reward per step exceeds tau, with a 95% stratified-bootstrap band (as rliable plots them)."""
    finals = {g.label: [t["final_average"] for t in g.transfer_runs()] for g in members}
    finals = {k: v for k, v in finals.items() if v}
    if not finals:
        log.notes.append(
            f"performance profile of {schedule_text(members[0].signature)}: no run has a "
            "complete task x policy matrix"
        )
        return
    every = np.concatenate([np.asarray(v) for v in finals.values()])
    pad = 0.05 * max(float(np.ptp(every)), 0.01)
    taus = np.linspace(float(every.min()) - pad, float(every.max()) + pad, 101)
    fig = Figure(figsize=(7, 4.5))
    ax = fig.add_subplot()
    for label, values in finals.items():
        curve = performance_profile(values, taus)
        ax.plot(taus, curve, linewidth=1.5, label=f"{label} ({len(values)})")
        if len(values) > 1:
            low, high = profile_band(values, taus)
            ax.fill_between(taus, low, high, alpha=0.15)
    ax.set_xlabel("final average reward per step (tau)")
    ax.set_ylabel("fraction of runs with score > tau")
    ax.set_ylim(-0.02, 1.02)
    ax.set_title(f"performance profile: {schedule_text(members[0].signature)}", fontsize=9)
    ax.legend(fontsize=7)
    fig.tight_layout()
    _save(fig, out_dir, rel, log)


def write_figures(groups: Sequence[Group], out_dir: Path) -> FigureLog:
    """Every figure the runs allow, under ``out_dir/figures/<group>/``.

    :param groups: the grouped runs.
    :param out_dir: the report directory.
    :returns: the files written (relative to ``out_dir``) and the figures left out, with reasons.
    """
    log = FigureLog()
    for g in groups:
        base = f"figures/{slug(g.label)}"
        for r in g.runs:
            name = slug(r.run_id)
            score_figure(r, out_dir, f"{base}/score_{name}.png", log)
            deviation_figure(r, out_dir, f"{base}/deviation_{name}.png", log)
        actions_figure(g, out_dir, f"{base}/actions.png", log)
        matrix_figure(g, out_dir, f"{base}/matrix.png", log)
        learning_curve_figure(g, out_dir, f"{base}/learning_curve.png", log)
    for i, (_sig, members) in enumerate(schedules(groups)):
        # one sub-task has nothing continual to profile, and a multi-task run is a reference
        if len(members[0].signature) > 1 and not is_multitask(members[0].runs[0]):
            profile_figure(members, out_dir, f"figures/profile_schedule{i + 1}.png", log)
    return log
