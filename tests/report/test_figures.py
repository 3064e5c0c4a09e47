"""What the report's figures show and how they read: drawn from hand-made run directories and
checked through their artists and the Agg renderer's text extents (no pixel comparison)."""

from __future__ import annotations

import itertools
from pathlib import Path

import numpy as np
import pytest
from matplotlib import colormaps
from matplotlib.collections import PathCollection
from matplotlib.colors import to_rgb
from matplotlib.figure import Figure
from matplotlib.image import AxesImage
from matplotlib.patches import Rectangle
from matplotlib.text import Text

from protocol.actions import ACTION_GROUPS, ACTIONS, NO_MOVEMENT, action_group, action_label
from tests.report.fakes import results_doc, write_run
from trackshift.report import figures
from trackshift.report.runs import Run, load_runs
from trackshift.report.tables import Group, group_runs

MATRIX = [
    [-0.9, -0.8, -0.85],  # the untrained policy: far below the trained ones
    [0.40, 0.30, 0.32],
    [0.36, 0.41, 0.33],
    [0.35, 0.38, 0.42],
]


def _runs(root: Path, doc: dict[str, object], traces: bool = False) -> list[Run]:
    write_run(root, doc, traces=traces)
    runs, skipped = load_runs([root])
    assert not skipped
    return runs


def _group(tmp_path: Path, matrix: list[list[float]] = MATRIX) -> Group:
    runs = []
    for seed in (1, 2):
        doc = results_doc("dqn-er", seed, [3, 2, 1], [3, 2, 1], schema=2, matrix=matrix)
        runs += _runs(tmp_path / f"seed{seed}", doc, traces=seed == 1)
    (group,) = group_runs(runs)
    return group


def _drawn(result: Figure | str) -> Figure:
    assert isinstance(result, Figure), result
    return result


def _texts(fig: Figure) -> list[Text]:
    return [t for t in fig.findobj(Text) if t.get_visible() and t.get_text().strip()]


def test_action_groups_are_derived_from_the_wheel_speeds() -> None:
    assert action_group(0.0, 0.0) == "stop"
    assert action_group(0.1, 0.1) == "straight"
    assert action_group(-0.05, -0.05) == "straight"
    assert action_group(0.0, 0.05) == "left"  # right wheel faster: counter-clockwise
    assert action_group(0.1, 0.05) == "right"
    assert action_group(0.1, -0.1) == "spin"
    assert action_group(-0.05, 0.1) == "spin"
    # the study's table: no movement is not "straight", and every other group is what it says
    assert ACTION_GROUPS[NO_MOVEMENT] == "stop"
    for (left, right), group in zip(ACTIONS, ACTION_GROUPS, strict=True):
        assert group != "straight" or left == right != 0.0
        assert group != "left" or right > left


def test_action_labels_give_the_paper_s_number_and_the_wheel_speeds() -> None:
    assert action_label(NO_MOVEMENT) == "1 (0, 0)"
    assert [action_label(i) for i in (2, 3, 8)] == ["3 (10, 10)", "4 (0, 5)", "9 (10, 5)"]


def test_the_action_figure_names_and_colours_each_action_by_its_speeds(tmp_path: Path) -> None:
    fig = _drawn(figures.draw_actions(_group(tmp_path)))
    first = fig.axes[0]
    ticks = [t.get_text() for t in first.get_yticklabels()]
    assert ticks == [action_label(i) for i in range(len(ACTIONS))]
    bars = [p for p in first.patches if isinstance(p, Rectangle)]
    assert len(bars) == len(ACTIONS)
    stop = figures.GROUP_COLOURS["stop"]
    straight = figures.GROUP_COLOURS["straight"]
    assert bars[NO_MOVEMENT].get_facecolor() == pytest.approx(_rgba(stop))
    assert bars[1].get_facecolor() == pytest.approx(_rgba(straight))
    legend = [t.get_text() for leg in fig.legends for t in leg.get_texts()]
    assert legend == ["stop", "straight", "left", "right"]  # no spin in the study's table


def _rgba(colour: str) -> tuple[float, ...]:
    from matplotlib.colors import to_rgba

    return to_rgba(colour)


def test_the_matrix_colour_scale_is_set_by_the_trained_rows(tmp_path: Path) -> None:
    assert figures.matrix_limits(np.array(MATRIX)) == (0.30, 0.42)
    fig = _drawn(figures.draw_matrix(_group(tmp_path)))
    (image,) = [a for a in fig.axes[0].get_children() if isinstance(a, AxesImage)]
    assert image.get_clim() == pytest.approx((0.30, 0.42))
    shown = image.get_array()
    assert shown is not None and bool(np.all(np.ma.getmaskarray(shown)[0]))  # untrained: grey


def test_a_matrix_with_no_trained_value_falls_back_to_the_untrained_row() -> None:
    grid = np.array([[-0.9, -0.5], [np.nan, np.nan], [np.nan, np.nan]])
    assert figures.matrix_limits(grid) == (-0.9, -0.5)
    lo, hi = figures.matrix_limits(np.array([[0.0], [0.2]]))
    assert lo < 0.2 < hi


def test_the_matrix_prints_every_value_inside_its_cell_and_boxes_the_diagonal(
    tmp_path: Path,
) -> None:
    fig = _drawn(figures.draw_matrix(_group(tmp_path)))
    ax = fig.axes[0]
    renderer = fig.canvas.get_renderer()  # type: ignore[attr-defined]
    cells = {(round(t.get_position()[1]), round(t.get_position()[0])): t for t in ax.texts}
    assert set(cells) == {(i, j) for i in range(4) for j in range(3)}
    for (i, j), text in cells.items():
        # both runs hold the same matrix: the mean and a zero spread
        assert text.get_text() == f"{MATRIX[i][j]:.3f}\n± 0.000"
        box = text.get_window_extent(renderer)
        (x0, y0), (x1, y1) = ax.transData.transform([(j - 0.5, i + 0.5), (j + 0.5, i - 0.5)])
        assert x0 <= box.x0 and box.x1 <= x1 and y0 <= box.y0 and box.y1 <= y1, (i, j)
    boxed = sorted(
        (round(p.get_x() + 0.5), round(p.get_y() + 0.5))
        for p in ax.patches
        if isinstance(p, Rectangle) and not p.get_fill()
    )
    assert boxed == [(0, 1), (1, 2), (2, 3)]  # (column k, row after S_k+1)


def test_text_on_a_cell_takes_the_colour_that_contrasts_more() -> None:
    viridis = colormaps["viridis"]
    assert figures.text_colour_on(viridis(0.0)) == "white"  # dark purple
    assert figures.text_colour_on(viridis(1.0)) == "black"  # yellow
    assert figures.text_colour_on((0.85, 0.85, 0.85, 1.0)) == "black"


def test_the_score_figure_puts_each_episode_at_its_training_steps(tmp_path: Path) -> None:
    (run,) = _runs(tmp_path / "run", results_doc("qtable", 1, [1, 2, 3], [1, 2, 3]))
    fig = _drawn(figures.draw_score(run))
    ax = fig.axes[0]
    (dots,) = [c for c in ax.collections if isinstance(c, PathCollection)]
    eps = run.episodes or []
    ends = [e.start_step + e.length for e in eps]
    assert dots.get_offsets()[:, 0].tolist() == ends
    assert dots.get_offsets()[:, 1].tolist() == [e.episode_return for e in eps]
    assert ax.get_xlim() == (0.0, 3000.0)  # three sub-tasks of 1,000 training steps


def _uneven_run(tmp_path: Path) -> Run:
    """Two long sub-tasks round two very short ones, whose names would overprint (one of them
    long enough to wrap onto two lines)."""
    tracks = ("straight", "zero", "slalom", "zero")
    doc = results_doc("dqn-er", 1, [1, 2, 3, 4], [1, 2, 3, 4], schema=2, tracks=tracks)
    for sub, steps in zip(doc["subtasks"], (50_000, 300, 300, 50_000), strict=True):
        sub["train_steps"] = steps
        sub["history"]["steps"] = steps
    inverted = {"camera_noise": 0.1, "scene": "inverted"}
    doc["subtasks"][1]["overrides"] = doc["settings"][1]["overrides"] = inverted
    (run,) = _runs(tmp_path / "uneven", doc)
    return run


def test_phase_names_sit_in_their_phase_and_never_overlap(tmp_path: Path) -> None:
    run = _uneven_run(tmp_path)
    phases = figures.run_phases(run)
    assert [(p.start, p.end) for p in phases] == [
        (0, 50_000),
        (50_000, 50_300),
        (50_300, 50_600),
        (50_600, 100_600),
    ]
    for draw in (figures.draw_score, _curve_of):
        fig = _drawn(draw(run))
        ax = fig.axes[0]
        renderer = fig.canvas.get_renderer()  # type: ignore[attr-defined]
        labels = [p.label for p in phases]
        names = [t for t in ax.texts if t.get_text().replace("\n", " ") in labels]
        assert [t.get_text().replace("\n", " ") for t in names] == labels
        assert "\n" in names[1].get_text()  # a tall name under a short one
        boxes = [t.get_window_extent(renderer) for t in names]
        for a, b in itertools.combinations(boxes, 2):
            assert not a.overlaps(b)
        axes_top = ax.get_window_extent(renderer).y1
        for p, box in zip(phases, boxes, strict=True):
            x0, x1 = ax.transData.transform([(p.start, 0), (p.end, 0)])[:, 0]
            assert box.y0 >= axes_top  # above the plot, not over the data
            if x1 - x0 >= box.width:  # room enough: the whole name is inside its span
                assert x0 <= box.x0 and box.x1 <= x1, p.label
            else:  # a narrow sub-task: its name is centred on it
                assert (box.x0 + box.x1) / 2 == pytest.approx((x0 + x1) / 2, abs=1.0)


def _curve_of(run: Run) -> Figure | str:
    (group,) = group_runs([run])
    return figures.draw_learning_curve(group)


def _every_figure(tmp_path: Path) -> list[Figure]:
    group = _group(tmp_path)
    return [
        _drawn(figures.draw_score(group.runs[0])),
        _drawn(figures.draw_deviation(group.runs[0])),
        _drawn(figures.draw_actions(group)),
        _drawn(figures.draw_matrix(group)),
        _drawn(figures.draw_learning_curve(group)),
        _drawn(figures.draw_profile([group])),
        _drawn(figures.draw_score(_uneven_run(tmp_path))),
    ]


def test_every_text_is_legible_on_a_markdown_page_and_inside_the_figure(tmp_path: Path) -> None:
    for fig in _every_figure(tmp_path):
        scale = figures.page_scale(fig)
        texts = _texts(fig)
        assert texts
        for t in texts:
            on_page = t.get_fontsize() * figures.DPI / 72 * scale
            assert on_page >= figures.MIN_TEXT_PX, (t.get_text(), on_page)
        # everything drawn (ticks in view, names, titles, legends) lies inside the canvas
        drawn = fig.get_tightbbox(fig.canvas.get_renderer())  # type: ignore[attr-defined]
        width, height = fig.get_size_inches()
        assert drawn is not None
        assert drawn.x0 >= -0.01 and drawn.y0 >= -0.01, fig.get_suptitle()
        assert drawn.x1 <= width + 0.01 and drawn.y1 <= height + 0.01, fig.get_suptitle()


def test_written_figures_have_the_resolution_the_legibility_assumes(tmp_path: Path) -> None:
    from PIL import Image

    out = tmp_path / "report"
    log = figures.write_figures([_group(tmp_path / "runs")], out)
    assert "figures/dqn-er/matrix.png" in log.written
    for rel in log.written:
        with Image.open(out / rel) as im:
            dpi = im.info["dpi"][0]
            assert dpi == pytest.approx(figures.DPI, abs=0.1)  # PNG stores pixels per metre
            assert im.size[0] <= figures.WIDTH_IN * figures.DPI + 1, rel


def test_the_profile_names_presets_within_its_schedule_and_bands_take_their_line_s_colour(
    tmp_path: Path,
) -> None:
    runs = []
    # dqn-agem's one run has no band: the bands' colours must not shift along by one
    for preset, seeds in (("dqn-agem", (1,)), ("dqn-er", (1, 2)), ("er-agem", (1, 2))):
        for seed in seeds:
            doc = results_doc(preset, seed, [3, 2, 1], [3, 2, 1], schema=2, matrix=MATRIX)
            runs += _runs(tmp_path / f"{preset}-{seed}", doc)
    # dqn-er also ran on a second schedule (a single-task reference, say): its label names the
    # schedule, which the profile's title already gives
    single = results_doc(
        "dqn-er", 1, [3], [3], tracks=("straight",), schema=2, matrix=[[0.1], [0.2]]
    )
    runs += _runs(tmp_path / "single", single)
    members = [g for g in group_runs(runs) if len(g.signature) == 3]
    assert "[" in next(g.label for g in members if g.preset == "dqn-er")
    fig = _drawn(figures.draw_profile(members))
    (ax,) = fig.axes
    legend = ax.get_legend()
    assert legend is not None
    texts = [t.get_text() for t in legend.get_texts()]
    assert texts == ["dqn-agem (1)", "dqn-er (2)", "er-agem (2)"]
    bands = ax.collections
    assert len(bands) == 2
    for line, band in zip(ax.get_lines()[1:], bands, strict=True):
        assert np.allclose(band.get_facecolor()[0][:3], to_rgb(line.get_color()))
