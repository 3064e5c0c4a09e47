"""Continual World's metrics against references (trackshift/report/benchmark.py), on hand-made
runs whose scores are computed by hand."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import pytest

from trackshift.report import benchmark
from trackshift.report.runs import Run

DEFAULT: dict[str, Any] = {}
INVERTED = {"scene": "inverted"}


def _run(
    settings: list[dict[str, Any]],
    history: list[float],
    matrix: list[list[float]] | None = None,
    curves: list[list[list[float]]] | None = None,
    preset: str = "dqn-er",
) -> Run:
    results: dict[str, Any] = {
        "run_id": "r",
        "preset": preset,
        "seed": 1,
        "subtasks": [
            {"track": "straight", "overrides": ov, "history": {"reward_per_step": h}}
            for ov, h in zip(settings, history, strict=True)
        ],
    }
    if matrix is not None:
        results["matrix"] = {"reward_per_step": matrix}
    if curves is not None:
        results["train_curve"] = curves
    return Run(Path("r"), results, 3)


def test_forward_transfer_is_continual_world_s_normalised_area() -> None:
    assert benchmark.forward_transfer(0.3, 0.1) == pytest.approx(0.2 / 0.4)
    assert benchmark.forward_transfer(0.1, 0.3) == pytest.approx(-0.2 / 0.2)
    assert benchmark.forward_transfer(0.3, 0.3) == 0.0
    with pytest.raises(ValueError, match="not below"):
        benchmark.forward_transfer(0.5, 0.5)


def test_recovery_counts_steps_to_ninety_percent_of_the_earlier_best() -> None:
    earlier = [[(500, 0.2), (1000, 0.4)], [(500, 0.3)]]
    # 0.9 x 0.4 = 0.36: the third window is the first at or above it
    assert benchmark.recovery_steps(earlier, [(500, 0.1), (1000, 0.35), (1500, 0.37)]) == 1500
    assert benchmark.recovery_steps(earlier, [(500, 0.37)]) == 500
    assert benchmark.recovery_steps(earlier, [(500, 0.1), (1000, 0.2)]) is None
    with pytest.raises(ValueError, match="not positive"):
        benchmark.recovery_steps([[(500, -0.2)]], [(500, 0.1)])
    with pytest.raises(ValueError, match="no earlier"):
        benchmark.recovery_steps([], [(500, 0.1)])


def test_references_are_found_by_schedule_shape() -> None:
    schedule_run = _run([DEFAULT, INVERTED, DEFAULT], [0.2, 0.1, 0.3])
    schedule = benchmark.settings_of(schedule_run)
    single_a = _run([DEFAULT], [0.1], [[-0.7], [0.36]])
    single_b = _run([DEFAULT], [0.3], [[-0.7], [0.40]])
    single_inv = _run([INVERTED], [0.0], [[0.05], [0.2]])
    mixed = {"mix": [DEFAULT, INVERTED], "mix_period": 500}
    multi = _run(
        [mixed, DEFAULT, INVERTED],
        [0.25, 0.0, 0.0],
        [[0, 0, 0], [0.3, 0.38, 0.22], [0, 0, 0], [0, 0, 0]],
    )
    other = _run([{"scene": "blue_grey"}], [0.4], [[0.0], [0.4]])  # not in the schedule
    refs = benchmark.references([schedule_run, single_a, single_b, single_inv, multi, other],
                                schedule)  # fmt: skip
    d, i = schedule[0], schedule[1]
    assert refs.single_auc == {d: pytest.approx(0.2), i: 0.0}
    assert refs.single_final == {d: pytest.approx(0.38), i: 0.2}
    assert refs.single_runs == {d: 2, i: 1}
    assert refs.multitask_final == {d: 0.38, i: 0.22} and refs.multitask_runs == 1

    scores = benchmark.run_scores(schedule_run, refs)
    # (0.2 - 0.2) / 0.3, (0.1 - 0) / 0.5, (0.3 - 0.2) / 0.3
    assert scores["forward_transfer"] == pytest.approx([0.0, 0.2, 0.1 / 0.3])
    assert scores["mean_forward_transfer"] == pytest.approx((0.0 + 0.2 + 0.1 / 0.3) / 3)
    # no training curves (results before schema 3): no recovery
    assert scores["recovery"] == [None, None, None] and scores["recovered"] == [None] * 3


def test_revisits_recover_from_the_training_curves() -> None:
    curves = [
        [[500, 0.1], [1000, 0.4]],  # default, best 0.4
        [[500, 0.0], [1000, 0.2]],  # inverted, first visit
        [[500, 0.3], [1000, 0.37]],  # default again: 0.37 >= 0.36 at 1,000 steps
        [[500, 0.1], [1000, 0.15]],  # inverted again: never reaches 0.18
    ]
    run = _run([DEFAULT, INVERTED, DEFAULT, INVERTED], [0.2, 0.1, 0.3, 0.1], curves=curves)
    refs = benchmark.references([run], benchmark.settings_of(run))
    scores = benchmark.run_scores(run, refs)
    assert scores["recovery"] == [None, None, 1000, None]
    assert scores["recovered"] == [None, None, True, False]
    assert scores["mean_recovery"] == 1000.0
    assert scores["forward_transfer"] == [None] * 4  # no single-task reference in the report


def markdown_lines(runs: list[Run]) -> list[str]:
    from trackshift.report.tables import _reference_section, group_runs

    groups = group_runs(runs)
    main = next(g for g in groups if len(g.signature) == 2)
    return _reference_section([main], runs)


def test_the_section_reports_forward_transfer_and_the_reference_levels() -> None:
    main = _run([DEFAULT, INVERTED], [0.2, 0.1], [[-0.7, 0.0], [0.36, 0.05], [0.3, 0.2]])
    single = _run([DEFAULT], [0.1], [[-0.7], [0.36]])
    lines = markdown_lines([main, single])
    table = [line for line in lines if line.startswith("| ")]
    # the reference table: default has one single-task run of area 0.1 and final 0.36
    assert any(line.startswith("| straight | 1 | 0.100 | 0.360 |") for line in table)
    # forward transfer of the run: (0.2 - 0.1) / 0.4 on default, none on inverted: 0.250
    row = next(line for line in table if line.startswith("| dqn-er | "))
    assert "0.250 [0.250, 0.250]" in row


def test_a_revisited_column_s_standard_errors_are_counted_once() -> None:
    from trackshift.report.tables import _cell_errors

    run = _run([DEFAULT, INVERTED, DEFAULT], [0.2, 0.1, 0.3])
    run.results["matrix_se"] = [[0.01, 0.02, 0.01], [0.03, None, 0.03]]
    run.results["setting_of_column"] = [0, 1, 0]  # column 2 is column 0's copy
    assert _cell_errors(run) == [0.01, 0.02, 0.03]
    del run.results["setting_of_column"]  # a reader without it counts every column
    assert _cell_errors(run) == [0.01, 0.02, 0.01, 0.03, 0.03]
    del run.results["matrix_se"]  # schema /2: none
    assert _cell_errors(run) == []


def test_the_loss_before_a_revisit_is_read_on_the_policy_that_starts_it() -> None:
    settings = benchmark.settings_of(_run([DEFAULT, INVERTED, DEFAULT, INVERTED], [0.0] * 4))
    grid = [
        [-0.7, -0.7, -0.7, -0.7],  # untrained
        [0.40, 0.10, 0.40, 0.10],  # after default: 0.40 on default
        [0.25, 0.30, 0.25, 0.30],  # after inverted: 0.30 on inverted; default has fallen to 0.25
        [0.45, 0.05, 0.45, 0.05],  # after default again: inverted has fallen to 0.05
        [0.20, 0.35, 0.20, 0.35],
    ]
    # default: 0.40 after its visit, 0.25 on the policy that starts its revisit (row 2);
    # inverted: 0.30, then 0.05 on row 3; sub-tasks 2 and 3 have no later visit
    assert benchmark.loss_before_revisit(grid, settings) == pytest.approx((0.15 + 0.25) / 2)
    # the end-of-run forgetting of the same run is (0.40 - 0.20 + 0.30 - 0.35 + 0.45 - 0.20) / 3
    # = 0.1333: the revisits repaired part of what was lost between the visits


def test_no_revisit_no_loss_before_one() -> None:
    settings = benchmark.settings_of(_run([DEFAULT, INVERTED], [0.0, 0.0]))
    assert benchmark.loss_before_revisit([[0.0, 0.0], [0.4, 0.0], [0.1, 0.3]], settings) is None
    with pytest.raises(ValueError, match="3 rows of 2"):
        benchmark.loss_before_revisit([[0.0, 0.0], [0.4, 0.0]], settings)


def test_the_interval_table_gives_the_loss_before_a_revisit_where_a_schedule_has_one() -> None:
    from trackshift.report.tables import _interval_section, group_runs

    def lines(settings: list[dict[str, Any]], grids: list[list[list[float]]]) -> list[str]:
        runs = [
            _run(settings, [0.0] * len(settings), grid, preset=preset)
            for preset, grid in zip(("dqn-er", "dqn-er", "dqn-gem", "dqn-gem"), grids, strict=True)
        ]
        for seed, run in enumerate(runs):
            run.results["seed"] = seed
        return _interval_section(group_runs(runs))

    def revisit(lost: float) -> list[list[float]]:
        return [[0.0] * 3, [0.4, 0.0, 0.4], [0.4 - lost, 0.3, 0.4 - lost], [0.4, 0.3, 0.4]]

    out = lines(
        [DEFAULT, INVERTED, DEFAULT], [revisit(0.1), revisit(0.2), revisit(0.0), revisit(0.0)]
    )
    head = next(line for line in out if line.startswith("| preset"))
    assert "| loss before revisit IQM | loss before revisit minus dqn-er |" in head
    gem = next(line for line in out if line.startswith("| dqn-gem | 2 |"))
    # dqn-gem loses nothing, dqn-er 0.15 on average: -0.15, and every dqn-gem run loses less
    assert gem.endswith("| -0.1500 [-0.2000, -0.1000] | 1.00 [1.00, 1.00] |")
    no_revisit = [[0.0] * 2, [0.4, 0.0], [0.3, 0.3]]
    out = lines([DEFAULT, INVERTED], [no_revisit] * 4)
    assert "loss before revisit" not in "\n".join(out)
