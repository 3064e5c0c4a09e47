"""The report's figures (PNG, matplotlib's Agg canvas; no display, no pyplot global state).

Per run: every Sigma_e on the training steps with the sub-tasks shaded (the paper's "score"
figure), and the deviation over the first evaluation steps of each trace. Per group of runs:
action frequencies of the frozen policies, the task x policy matrix as a heat map, and the
learning curves. Per schedule: the performance profile of the runs' final averages (Agarwal et
al. 2021). A figure is made only from what the runs hold; what is left out is returned as a note
saying why.

Each ``draw_*`` function returns the figure, or a string saying why it cannot be drawn; the
``*_figure`` functions write it. Sizes and fonts are chosen for a page that shows a PNG at most
:data:`PAGE_WIDTH_PX` wide (a GitHub markdown column): every text is at least
:data:`MIN_TEXT_PX` pixels high there.
"""

from __future__ import annotations

import functools
import re
import textwrap
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal, ParamSpec, TypeVar

import numpy as np
from matplotlib import colormaps, rc_context
from matplotlib.axes import Axes
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.collections import LineCollection
from matplotlib.figure import Figure
from matplotlib.patches import Patch, Rectangle
from matplotlib.text import Text
from matplotlib.ticker import FuncFormatter
from matplotlib.typing import RcKeyType

from protocol.actions import (
    ACTION_GROUPS,
    ACTION_LABEL_UNIT,
    N_ACTIONS,
    ActionGroup,
    action_label,
)
from protocol.deviation import normalised_deviation
from trackshift.report.benchmark import is_multitask
from trackshift.report.intervals import performance_profile, profile_band
from trackshift.report.runs import Run, no_curve_reason
from trackshift.report.tables import (
    Group,
    matrix_row_label,
    schedule_text,
    schedules,
    setting_label,
)

GROUP_COLOURS: dict[ActionGroup, str] = {
    "stop": "#1a1a1a",
    "straight": "#8c8c8c",
    "left": "#f28e2b",
    "right": "#4e79a7",
    "spin": "#b07aa1",
}
"""The paper's colours (straight grey, left orange, right blue), plus black for standing still
and purple for turning on the spot."""

RUNNING_WINDOW = 50
"""Episodes in the running average that colours the score figure."""

DPI = 150
"""Pixels per inch of the written PNGs (and of the figures' canvases)."""

PAGE_WIDTH_PX = 900
"""Widest a page shows a PNG (GitHub's markdown column); a wider PNG is scaled down to it."""

MIN_TEXT_PX = 11.0
"""Smallest font size, in pixels on such a page, of any text in a figure."""

WIDTH_IN = 7.5
"""Width of the wide figures, inches (1,125 px at :data:`DPI`: shown at 80%)."""

STYLE: dict[RcKeyType, Any] = {
    "font.size": 9,
    "axes.titlesize": 9.5,
    "axes.labelsize": 9,
    "xtick.labelsize": 8,
    "ytick.labelsize": 8,
    "legend.fontsize": 8,
    "legend.title_fontsize": 8,
    "figure.titlesize": 10,
    "axes.spines.top": False,
    "axes.spines.right": False,
}
"""matplotlib settings of every figure; the smallest font (8 pt) is 13 px on the page."""

PHASE_SHADE = "#ebebeb"
"""Background of every other sub-task on a training-step axis."""

DIAGONAL_COLOUR = "#d62728"
"""Boxes round the matrix's diagonal (each policy on the sub-task it was trained on): red is
visible on both ends of viridis."""

_P = ParamSpec("_P")
_R = TypeVar("_R")


@dataclass
class FigureLog:
    """Figures written (relative to the report directory) and figures left out, with reasons."""

    written: list[str] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)


@dataclass(frozen=True)
class Phase:
    """One sub-task's span on the training-step axis."""

    start: float
    """First training step of the sub-task (counted over the whole run)."""
    end: float
    """Training step after its last."""
    label: str
    """What the figure calls it (``S2 zero``)."""


def slug(text: str) -> str:
    """A file-name-safe form of a label or run id."""
    return re.sub(r"[^A-Za-z0-9._-]+", "_", text).strip("_") or "x"


def _styled(draw: Callable[_P, _R]) -> Callable[_P, _R]:
    """Run ``draw`` under :data:`STYLE` and lay its figure out there (ticks are made lazily at
    the first draw and take the settings in force then)."""

    @functools.wraps(draw)
    def styled(*args: _P.args, **kwargs: _P.kwargs) -> _R:
        with rc_context(STYLE):
            out = draw(*args, **kwargs)
            if isinstance(out, Figure):
                out.canvas.draw()
        return out

    return styled


def new_figure(width: float, height: float) -> Figure:
    """A figure of ``width`` x ``height`` inches at :data:`DPI` on an Agg canvas, laid out by
    matplotlib's constrained layout (labels outside the axes get room)."""
    fig = Figure(figsize=(width, height), dpi=DPI, layout="constrained")
    FigureCanvasAgg(fig)
    return fig


def page_scale(fig: Figure) -> float:
    """How much a page showing the PNG at most :data:`PAGE_WIDTH_PX` wide shrinks it."""
    return min(1.0, PAGE_WIDTH_PX / (fig.get_figwidth() * DPI))


def text_colour_on(rgba: Sequence[float] | np.ndarray) -> Literal["black", "white"]:
    """Black or white, whichever contrasts more with a background colour (WCAG 2 relative
    luminance and contrast ratio).

    :param rgba: the background, components in 0..1 (alpha ignored).
    """
    lin = [float(c) / 12.92 if c <= 0.04045 else ((c + 0.055) / 1.055) ** 2.4 for c in rgba[:3]]
    lum = 0.2126 * lin[0] + 0.7152 * lin[1] + 0.0722 * lin[2]
    return "black" if (lum + 0.05) / 0.05 >= 1.05 / (lum + 0.05) else "white"


def _save(fig: Figure, out_dir: Path, rel: str, log: FigureLog) -> None:
    path = out_dir / rel
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=DPI)
    log.written.append(rel)


def _keep(drawn: Figure | str, out_dir: Path, rel: str, log: FigureLog) -> None:
    if isinstance(drawn, str):
        log.notes.append(drawn)
    else:
        _save(drawn, out_dir, rel, log)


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


# -- training-step axis ---------------------------------------------------------------------
def run_phases(run: Run) -> list[Phase]:
    """Each sub-task's span of training steps, laid end to end: from ``train_steps``, or from
    the episodes when a run does not give it."""
    subs = run.subtasks
    labels = [setting_label(i, str(s["track"]), s.get("overrides")) for i, s in enumerate(subs)]
    train = [int(s.get("train_steps", 0)) for s in subs]
    if all(t > 0 for t in train):
        edges = np.concatenate([[0], np.cumsum(train)])
        return [Phase(float(edges[i]), float(edges[i + 1]), lab) for i, lab in enumerate(labels)]
    phases = []
    for i, lab in enumerate(labels):
        eps = [e for e in run.episodes or [] if e.subtask == i]
        if eps:
            end = max(e.start_step + e.length for e in eps)
            phases.append(Phase(float(eps[0].start_step), float(end), lab))
    return phases


def _steps_formatter(value: float, _pos: int) -> str:
    return f"{value / 1000:g}k" if abs(value) >= 1000 else f"{value:g}"


def mark_phases(ax: Axes, phases: Sequence[Phase]) -> list[Text]:
    """Shade every other sub-task, dash the boundaries, and name each sub-task above the axes.

    A name is centred on its span (kept inside the axes); one that would overlap a name already
    placed goes a row higher, so no two overlap however short a sub-task is. The axes must have
    their final width (the figure drawn once): positions are worked out in pixels.

    :returns: the names, in the order of ``phases``.
    """
    fig = ax.get_figure()
    assert isinstance(fig, Figure)
    ax.xaxis.set_major_formatter(FuncFormatter(_steps_formatter))
    for i, p in enumerate(phases):
        if i % 2 == 1:
            ax.axvspan(p.start, p.end, color=PHASE_SHADE, zorder=0, linewidth=0)
        if i > 0:
            ax.axvline(p.start, color="black", linestyle="--", linewidth=0.8, zorder=1)
    if phases:
        ax.set_xlim(phases[0].start, phases[-1].end)
    canvas: Any = fig.canvas  # an Agg canvas (new_figure); its methods are untyped
    canvas.draw()
    renderer = canvas.get_renderer()
    box = ax.get_window_extent(renderer)
    gap = 6.0  # px between names in a row, and between rows
    rows: list[list[tuple[float, float]]] = []  # the x spans taken in each row
    placed: list[tuple[str, float, float, int]] = []  # text, centre x, height (px), row
    for p in phases:
        text = "\n".join(textwrap.wrap(p.label, 32))
        probe = ax.text(0, 0, text, transform=None)
        extent = probe.get_window_extent(renderer)
        probe.remove()
        half = extent.width / 2
        mid = ax.transData.transform(((p.start + p.end) / 2, 0))[0]
        mid = min(max(mid, box.x0 + half), box.x1 - half)
        row = next(
            (
                k
                for k, taken in enumerate(rows)
                if all(mid + half + gap <= a or b + gap <= mid - half for a, b in taken)
            ),
            len(rows),
        )
        if row == len(rows):
            rows.append([])
        rows[row].append((mid - half, mid + half))
        placed.append((text, mid, extent.height, row))
    # each row sits on the tallest name of the rows below it (wrapped names are taller)
    heights = [max(h for _t, _m, h, r in placed if r == k) for k in range(len(rows))]
    bottoms = np.concatenate([[0.0], np.cumsum(np.asarray(heights) + gap)])
    names: list[Text] = [
        ax.annotate(
            text,
            ((mid - box.x0) / box.width, 1.0),
            xycoords="axes fraction",
            xytext=(0, (4.0 + float(bottoms[row])) * 72 / fig.dpi),
            textcoords="offset points",
            ha="center",
            va="bottom",
            annotation_clip=False,
        )
        for text, mid, _h, row in placed
    ]
    return names


# -- per run --------------------------------------------------------------------------------
@_styled
def draw_score(run: Run) -> Figure | str:
    """Every Sigma_e on the training steps: a line over the steps the episode lasted at the
    height of its return, a dot where it ended, coloured by the running average; the
    sub-tasks shaded and named."""
    eps = run.episodes
    if not eps:
        return f"score figure of {run.run_id}: no episodes (episodes.csv absent or empty)"
    returns = np.array([e.episode_return for e in eps])
    start = np.array([e.start_step for e in eps], dtype=np.float64)
    end = start + np.array([e.length for e in eps], dtype=np.float64)
    avg = running_mean(returns)
    fig = new_figure(WIDTH_IN, 3.8)
    ax = fig.add_subplot()
    cmap = colormaps["viridis"]
    segments = np.stack([np.column_stack([start, returns]), np.column_stack([end, returns])], 1)
    lines = LineCollection(list(segments), cmap=cmap, linewidths=1.5, zorder=2)
    lines.set_array(avg)
    ax.add_collection(lines)
    dots = ax.scatter(end, returns, s=6, c=avg, cmap=cmap, linewidths=0, zorder=3)
    lines.set_clim(*dots.get_clim())
    fig.colorbar(dots, ax=ax, label=f"running average of Sigma_e\n(last {RUNNING_WINDOW} episodes)")
    ax.set_xlabel("training step (whole run)")
    ax.set_ylabel("Sigma_e (episode return)")
    fig.suptitle(
        f"{run.preset} seed {run.seed}: every training episode's return (line: the steps it lasted)"
    )
    ax.autoscale_view()
    mark_phases(ax, run_phases(run))
    return fig


def score_figure(run: Run, out_dir: Path, rel: str, log: FigureLog) -> None:
    """Write :func:`draw_score` of ``run`` to ``out_dir/rel`` (or note why not)."""
    _keep(draw_score(run), out_dir, rel, log)


@_styled
def draw_deviation(run: Run) -> Figure | str:
    """Normalised deviation (d - W/2)/(W/2) per trace: rows policies, columns settings."""
    if not run.traces:
        why = "schema /1 writes no traces" if run.schema_version < 2 else "no traces/ in the run"
        return f"deviation figure of {run.run_id}: {why}"
    rows = sorted({t.after_subtask for t in run.traces})
    cols = sorted({t.setting_index for t in run.traces})
    fig = new_figure(min(WIDTH_IN, 2.5 * len(cols) + 1.2), 1.25 * len(rows) + 1.2)
    axes = fig.subplots(len(rows), len(cols), squeeze=False, sharex=True, sharey=True)
    labels = {i: s["track"] for i, s in enumerate(run.subtasks)}
    for t in run.traces:
        ax = axes[rows.index(t.after_subtask)][cols.index(t.setting_index)]
        norm = (normalised_deviation(d) for d in t.deviation)
        dev = np.array([np.nan if e is None else e for e in norm])
        ax.plot(np.arange(dev.size), dev, linewidth=0.8, color="#4e79a7")
        lost = np.flatnonzero(np.isnan(dev))
        if lost.size:
            ax.plot(lost, np.full(lost.size, 1.05), "|", color="#e15759", markersize=5)
    for i, r in enumerate(rows):
        axes[i][0].set_ylabel("untrained" if r < 0 else f"after S{r + 1}")
    for j, c in enumerate(cols):
        axes[0][j].set_title(f"on S{c + 1} {labels.get(c, '')}")
        axes[-1][j].set_xlabel("evaluation step")
    for ax in axes.flat:
        ax.set_ylim(-1.1, 1.15)
        ax.axhline(0.0, color="grey", linewidth=0.5)
    fig.suptitle(
        f"{run.preset} seed {run.seed}: deviation (d - W/2)/(W/2) of each frozen policy\n"
        "over the first evaluation steps (red ticks: line lost)"
    )
    return fig


def deviation_figure(run: Run, out_dir: Path, rel: str, log: FigureLog) -> None:
    """Write :func:`draw_deviation` of ``run`` to ``out_dir/rel`` (or note why not)."""
    _keep(draw_deviation(run), out_dir, rel, log)


# -- per group ------------------------------------------------------------------------------
@_styled
def draw_actions(group: Group) -> Figure | str:
    """Action frequencies of each sub-task's frozen policy on its own setting (mean over runs):
    one horizontal bar per action, named by its number and wheel speeds and coloured by what
    the speeds do (:func:`protocol.actions.action_group`)."""
    cols = group.columns
    freqs: list[list[np.ndarray]] = [[] for _ in cols]
    for r in group.runs:
        for i, s in enumerate(r.subtasks):
            counts = s["last_policy"].get("action_counts")
            if counts and sum(counts) > 0:
                freqs[i].append(np.asarray(counts, dtype=np.float64) / sum(counts))
    if not any(freqs):
        return f"action figure of {group.label}: no action counts in the runs"
    fig = new_figure(min(WIDTH_IN, 2.1 * len(cols) + 1.4), 3.6)
    axes = fig.subplots(1, len(cols), squeeze=False, sharey=True, sharex=True)[0]
    colours = [GROUP_COLOURS[g] for g in ACTION_GROUPS]
    y = np.arange(N_ACTIONS)
    for ax, col, f in zip(axes, cols, freqs, strict=True):
        if f:
            arr = np.stack(f)
            err = arr.std(axis=0, ddof=1) if len(f) > 1 else None
            ax.barh(y, arr.mean(axis=0), color=colours, xerr=err, capsize=2)
        ax.set_title("\n".join(textwrap.wrap(f"{col} (runs: {len(f)})", 24)))
        ax.set_xlabel("frequency")
        ax.grid(axis="x", linewidth=0.4, alpha=0.5)
    axes[0].set_yticks(y, [action_label(a) for a in range(N_ACTIONS)])
    axes[0].invert_yaxis()  # action 1 on top, as in the paper's table
    axes[0].set_ylabel(f"action {ACTION_LABEL_UNIT}")
    present = [g for g in GROUP_COLOURS if g in ACTION_GROUPS]
    fig.legend(
        handles=[Patch(color=GROUP_COLOURS[g], label=g) for g in present],
        loc="outside lower center",
        ncols=len(present),
        frameon=False,
    )
    fig.suptitle(
        f"{group.label}: actions of the policy frozen after each sub-task, on its own setting"
    )
    return fig


def actions_figure(group: Group, out_dir: Path, rel: str, log: FigureLog) -> None:
    """Write :func:`draw_actions` of ``group`` to ``out_dir/rel`` (or note why not)."""
    _keep(draw_actions(group), out_dir, rel, log)


def matrix_limits(mean: np.ndarray) -> tuple[float, float]:
    """The colour scale of the matrix heat map: the range of the trained policies' rows (1..n).

    The untrained row is left out: its scores (often far below) would stretch the scale until
    the differences between trained policies, which forgetting is, all look alike. When no
    trained cell holds a value, the untrained row's range is used; a single value is padded.

    :param mean: the (n + 1) x n matrix, NaN where nothing was evaluated.
    """
    values = mean[1:][np.isfinite(mean[1:])]
    if values.size == 0:
        values = mean[np.isfinite(mean)]
    if values.size == 0:
        return 0.0, 1.0
    lo, hi = float(values.min()), float(values.max())
    if hi - lo < 1e-9:
        lo, hi = lo - 0.5e-3, hi + 0.5e-3
    return lo, hi


@_styled
def draw_matrix(group: Group) -> Figure | str:
    """The mean task x policy matrix (reward per step) as a heat map: the trained rows on one
    colour scale (:func:`matrix_limits`), the untrained row grey, every value printed, the
    diagonal boxed."""
    mm = group.mean_matrix()
    cells = group.matrix_cells()
    if mm is None or cells is None:
        return (
            f"matrix heat map of {group.label}: no run holds a task x policy matrix "
            "(schema /1, or the matrix was not evaluated)"
        )
    mean, count = mm
    n = mean.shape[1]
    fig = new_figure(min(WIDTH_IN, 1.6 * n + 2.6), 0.62 * (n + 1) + 1.6)
    ax = fig.add_subplot()
    lo, hi = matrix_limits(mean)
    shown = np.ma.masked_invalid(mean)
    shown[0] = np.ma.masked  # on no scale: grey, its values printed
    cmap = colormaps["viridis"].with_extremes(bad="#d9d9d9")
    im = ax.imshow(shown, cmap=cmap, vmin=lo, vmax=hi, aspect="auto")
    fig.colorbar(im, ax=ax, label="reward per step\n(trained policies)")
    several = int(count.max()) > 1
    for i in range(n + 1):
        for j in range(n):
            c = cells[i][j]
            if c.mean is None:
                text, colour = "n/a", "black"
            else:
                text = f"{c.mean:.3f}" + (f"\n± {c.std:.3f}" if c.std is not None else "")
                colour = "black" if i == 0 else text_colour_on(cmap((c.mean - lo) / (hi - lo)))
            ax.text(j, i, text, ha="center", va="center", color=colour, fontsize=8.5)
    for k in range(n):
        ax.add_patch(
            Rectangle(
                (k - 0.5, k + 0.5), 1, 1, fill=False, edgecolor=DIAGONAL_COLOUR, linewidth=2.2
            )
        )
    ax.axhline(0.5, color="white", linewidth=3)
    ax.set_xticks(range(n), ["\n".join(textwrap.wrap(c, 16)) for c in group.columns])
    ax.set_yticks(range(n + 1), [matrix_row_label(i) for i in range(n + 1)])
    ax.tick_params(length=0)
    for side in ("top", "right", "bottom", "left"):
        ax.spines[side].set_visible(False)
    ax.set_xlabel("evaluated on")
    ax.set_ylabel("policy")
    spread = ", ± sd over runs" if several else ""
    # a label that names its schedule is long: wrapped, it stays inside the figure
    head = f"{group.label}: task x policy matrix (runs: {int(count.max())}{spread})"
    ax.set_title(
        "\n".join(textwrap.wrap(head, 90))
        + "\nboxed: each policy on the sub-task it was trained on; untrained row off the scale"
    )
    return fig


def matrix_figure(group: Group, out_dir: Path, rel: str, log: FigureLog) -> None:
    """Write :func:`draw_matrix` of ``group`` to ``out_dir/rel`` (or note why not)."""
    _keep(draw_matrix(group), out_dir, rel, log)


def _curve_xy(run: Run) -> tuple[np.ndarray, np.ndarray]:
    """Learning-curve points on the whole run's training-step axis."""
    pts = sorted(run.learning_curve, key=lambda p: (int(p["subtask"]), int(p["step"])))
    train = [int(s.get("train_steps", 0)) for s in run.subtasks]
    offsets = np.concatenate([[0], np.cumsum(train)]).astype(np.float64)
    steps = [float(p["step"]) for p in pts]
    subs = [int(p["subtask"]) for p in pts]
    # The evaluator reports the learner's step; if it restarts per sub-task, lay phases end to end.
    restarts = any(subs[i] > subs[i - 1] and steps[i] < steps[i - 1] for i in range(1, len(pts)))
    x = np.array([s + (offsets[k] if restarts else 0.0) for s, k in zip(steps, subs, strict=True)])
    y = np.array([float(p["reward_per_step"]) for p in pts])
    return x, y


def _no_curve(run: Run) -> str:
    if run.schema_version < 2:
        return "schema /1 has none"
    return no_curve_reason(run)


@_styled
def draw_learning_curve(group: Group) -> Figure | str:
    """Reward per step of periodic greedy evaluations on the current sub-task, per run."""
    runs = [r for r in group.runs if r.learning_curve]
    if not runs:
        reasons = sorted({_no_curve(r) for r in group.runs})
        return f"learning curves of {group.label}: no run holds a learning curve: " + "; ".join(
            reasons
        )
    fig = new_figure(WIDTH_IN, 3.6)
    ax = fig.add_subplot()
    for r in runs:
        x, y = _curve_xy(r)
        ax.plot(x, y, marker=".", linewidth=1, label=f"seed {r.seed}", zorder=2)
    ax.set_xlabel("training step (whole run)")
    ax.set_ylabel("greedy reward per step")
    fig.suptitle(f"{group.label}: learning curves on the current sub-task's setting")
    ax.legend()
    mark_phases(ax, run_phases(runs[0]))
    return fig


def learning_curve_figure(group: Group, out_dir: Path, rel: str, log: FigureLog) -> None:
    """Write :func:`draw_learning_curve` of ``group`` to ``out_dir/rel`` (or note why not)."""
    _keep(draw_learning_curve(group), out_dir, rel, log)


@_styled
def draw_profile(members: Sequence[Group]) -> Figure | str:
    """Performance profiles of one schedule's presets: the fraction of runs whose final average
    reward per step exceeds tau, with a 95% stratified-bootstrap band (as rliable plots them)."""
    finals = {g.name: [t["final_average"] for t in g.transfer_runs()] for g in members}
    finals = {k: v for k, v in finals.items() if v}
    if not finals:
        return (
            f"performance profile of {schedule_text(members[0].signature)}: no run has a "
            "complete task x policy matrix"
        )
    every = np.concatenate([np.asarray(v) for v in finals.values()])
    pad = 0.05 * max(float(np.ptp(every)), 0.01)
    taus = np.linspace(float(every.min()) - pad, float(every.max()) + pad, 101)
    fig = new_figure(6, 4.2)
    ax = fig.add_subplot()
    for label, values in finals.items():
        curve = performance_profile(values, taus)
        (line,) = ax.plot(taus, curve, linewidth=1.5, label=f"{label} ({len(values)})")
        if len(values) > 1:
            low, high = profile_band(values, taus)
            # the line's own colour: left alone, the band takes the next one in the cycle
            ax.fill_between(taus, low, high, alpha=0.15, color=line.get_color())
    ax.set_xlabel("final average reward per step (tau)")
    ax.set_ylabel("fraction of runs with score > tau")
    ax.set_ylim(-0.02, 1.02)
    title = f"performance profile: {schedule_text(members[0].signature)}"
    ax.set_title("\n".join(textwrap.wrap(title, 70)))
    ax.legend(title="preset (runs)")
    return fig


def profile_figure(members: Sequence[Group], out_dir: Path, rel: str, log: FigureLog) -> None:
    """Write :func:`draw_profile` of ``members`` to ``out_dir/rel`` (or note why not)."""
    _keep(draw_profile(members), out_dir, rel, log)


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
