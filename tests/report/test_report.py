"""``trackshift report`` on hand-made run directories: tables, figures, skipped paths."""

from __future__ import annotations

import csv
import json
import math
from pathlib import Path

import numpy as np
import pytest

from services.evaluator.transfer import transfer_metrics
from tests.report.fakes import results_doc, write_run
from trackshift.report.make import main, make_report
from trackshift.report.runs import load_runs
from trackshift.report.tables import summarize

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"
MATRIX = [
    [0.0, 0.1, -0.2],
    [0.4, 0.2, 0.0],
    [0.5, 0.45, 0.1],
    [0.1, 0.35, 0.4],
]


def _csv(path: Path) -> list[dict[str, str]]:
    with path.open() as f:
        return list(csv.DictReader(f))


def _cell(rows: list[dict[str, str]], **want: str) -> dict[str, str]:
    hits = [r for r in rows if all(r[k] == v for k, v in want.items())]
    assert len(hits) == 1, (want, hits)
    return hits[0]


@pytest.fixture
def runs_root(tmp_path: Path) -> Path:
    """Two /1 runs of qtable (paths do not say the preset), one /2 run of dqn-er with traces."""
    root = tmp_path / "runs"
    write_run(root / "a" / "one", results_doc("qtable", 1, [100, -50, 20], [10, 5, -1]))
    write_run(root / "b", results_doc("qtable", 2, [110, -70, 40], [14, 1, 3]))
    doc = results_doc("dqn-er", 1, [300, 200, 100], [40, 30, 20], schema=2, matrix=MATRIX)
    write_run(root / "deep" / "seed1", doc, traces=True)
    return root


def test_mean_and_std_over_runs_of_a_preset(runs_root: Path, tmp_path: Path) -> None:
    out = tmp_path / "report"
    report = make_report([runs_root], out)
    assert [g.label for g in report.groups] == ["dqn-er", "qtable"]
    rows = _csv(out / "tables.csv")
    common = {"group": "qtable", "table": "phases", "metric": "sum_reward"}
    s1 = _cell(rows, **common, part="history", column="S1 straight")
    assert s1["n"] == "2"
    assert float(s1["mean"]) == pytest.approx(105.0)
    assert float(s1["std"]) == pytest.approx(math.sqrt(50.0))  # sample std, n - 1
    s2 = _cell(rows, **common, part="history", column="S2 zero")
    assert float(s2["mean"]) == pytest.approx(-60.0)
    assert float(s2["std"]) == pytest.approx(math.sqrt(200.0))
    overall = _cell(rows, **common, part="history", column="overall")
    assert float(overall["mean"]) == pytest.approx(75.0)  # (70 + 80) / 2
    lp = _cell(rows, **common, part="last_policy", column="S3 slalom")
    assert float(lp["mean"]) == pytest.approx(1.0)
    assert float(lp["std"]) == pytest.approx(math.sqrt(8.0))
    # reward per step: sum / 1000 steps; mean episode return: sum / 10 episodes
    rps = _cell(
        rows, group="qtable", metric="reward_per_step", part="history", column="S1 straight"
    )
    assert float(rps["mean"]) == pytest.approx(0.105)
    mer = _cell(
        rows, group="qtable", metric="mean_episode_return", part="history", column="S1 straight"
    )
    assert float(mer["mean"]) == pytest.approx(10.5)
    # a group of one run has no standard deviation
    one = _cell(rows, group="dqn-er", metric="sum_reward", part="history", column="overall")
    assert (one["n"], one["std"]) == ("1", "")
    md = (out / "tables.md").read_text()
    assert "105.0 ± 7.1" in md
    assert "| qtable | 2 |" in md


def test_transfer_table_from_matrix(runs_root: Path, tmp_path: Path) -> None:
    out = tmp_path / "report"
    make_report([runs_root], out, figures=False)
    rows = _csv(out / "tables.csv")
    want = transfer_metrics(MATRIX)
    got = _cell(rows, group="dqn-er", table="transfer", column="all", metric="mean_forgetting")
    assert float(got["mean"]) == pytest.approx(want["mean_forgetting"]) == pytest.approx(0.2)
    fwt = _cell(
        rows, group="dqn-er", table="transfer", column="S3 slalom", metric="forward_transfer"
    )
    assert float(fwt["mean"]) == pytest.approx(0.3)
    # S1: after S1 0.4, best later 0.5 (after S2), final 0.1
    best = _cell(
        rows, group="dqn-er", table="transfer", column="S1 straight", metric="forgetting_from_best"
    )
    assert float(best["mean"]) == pytest.approx(0.4)
    plain = _cell(rows, group="dqn-er", table="transfer", column="S1 straight", metric="forgetting")
    assert float(plain["mean"]) == pytest.approx(0.3)
    assert not [r for r in rows if r["group"] == "qtable" and r["table"] == "transfer"]
    md = (out / "tables.md").read_text()
    assert "Forgetting and transfer" in md
    assert "0.2000" in md
    assert "forgetting from best S1" in md


def test_every_expected_figure_is_a_png(runs_root: Path, tmp_path: Path) -> None:
    out = tmp_path / "report"
    report = make_report([runs_root], out)
    expected = {
        "figures/qtable/score_qtable-s1-abcd.png",
        "figures/qtable/score_qtable-s2-abcd.png",
        "figures/qtable/actions.png",
        "figures/dqn-er/score_dqn-er-s1-abcd.png",
        "figures/dqn-er/deviation_dqn-er-s1-abcd.png",
        "figures/dqn-er/actions.png",
        "figures/dqn-er/matrix.png",
        "figures/dqn-er/learning_curve.png",
        # the schedule's performance profile: the dqn-er run's complete matrix, no qtable run
        "figures/profile_schedule1.png",
    }
    assert set(report.figures) == expected
    for rel in expected:
        data = (out / rel).read_bytes()
        assert data.startswith(PNG_MAGIC) and len(data) > 1000, rel
    # the /1 runs have no matrix, traces or curve: left out, and the report says why
    assert not (out / "figures/qtable/matrix.png").exists()
    notes = "\n".join(report.figure_notes)
    assert "matrix heat map of qtable" in notes
    assert "learning curves of qtable" in notes
    assert "deviation figure of qtable-s1-abcd: schema /1" in notes
    assert "figures/dqn-er/matrix.png" in (out / "tables.md").read_text()


def test_skipped_paths_are_named_with_reasons(runs_root: Path, tmp_path: Path) -> None:
    partial = runs_root / "partial"
    partial.mkdir()
    (partial / "config.json").write_text("{}")
    foreign = runs_root / "foreign"
    foreign.mkdir()
    (foreign / "results.json").write_text(json.dumps({"schema": "someone.else/3"}))
    broken = runs_root / "broken"
    broken.mkdir()
    (broken / "results.json").write_text("{not json")
    bad_field = runs_root / "badfield"
    doc = results_doc("qtable", 3, [1, 2, 3], [1, 2, 3])
    del doc["subtasks"][1]["history"]["reward_per_step"]
    write_run(bad_field, doc)
    empty = tmp_path / "empty"
    empty.mkdir()
    missing = tmp_path / "missing"
    runs, skipped = load_runs([runs_root, empty, missing])
    assert len(runs) == 3
    reasons = {s.path.name: s.reason for s in skipped}
    assert "partial run: no results.json" in reasons["partial"]
    assert "schema 'someone.else/3'" in reasons["foreign"]
    assert "not valid JSON" in reasons["broken"]
    assert "subtasks[1].history.reward_per_step" in reasons["badfield"]
    assert "no run directory inside" in reasons["empty"]
    assert reasons["missing"] == "does not exist"
    out = tmp_path / "report"
    assert main([str(runs_root), str(empty), str(missing), "--out", str(out)]) == 0
    md = (out / "tables.md").read_text()
    for name in ("partial", "foreign", "broken", "badfield", "empty", "missing"):
        assert f"{name}`: " in md, name


def test_nothing_to_report_exits_1_with_reasons(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    empty = tmp_path / "empty"
    (empty / "sub").mkdir(parents=True)
    partial = tmp_path / "partial"
    partial.mkdir()
    (partial / "config.json").write_text("{}")
    assert main([str(empty), str(partial), "--out", str(tmp_path / "r")]) == 1
    err = capsys.readouterr().err
    assert "no run directory inside" in err
    assert "partial run" in err
    assert not (tmp_path / "r").exists()


def test_incomplete_matrix_draws_heat_map_but_no_transfer(tmp_path: Path) -> None:
    grid: list[list[float | None]] = [row[:] for row in MATRIX]
    grid[0][2] = None  # a cell the run did not evaluate
    write_run(tmp_path / "run", results_doc("gem", 1, [1, 2, 3], [1, 2, 3], 2, matrix=grid))
    report = make_report([tmp_path / "run"], tmp_path / "out")
    assert "figures/gem/matrix.png" in report.figures
    md = (tmp_path / "out" / "tables.md").read_text()
    assert "no forgetting or transfer to report" in md


def test_matrix_table_is_the_cell_wise_mean_and_spread_over_runs(tmp_path: Path) -> None:
    other = [[v + 0.2 for v in row] for row in MATRIX]
    write_run(tmp_path / "s1", results_doc("dqn-er", 1, [1, 2, 3], [1, 2, 3], 2, matrix=MATRIX))
    write_run(tmp_path / "s2", results_doc("dqn-er", 2, [1, 2, 3], [1, 2, 3], 2, matrix=other))
    out = tmp_path / "out"
    make_report([tmp_path], out, figures=False)
    rows = _csv(out / "tables.csv")
    cell = _cell(rows, group="dqn-er", table="matrix", part="after S2", column="S3 slalom")
    assert cell["n"] == "2"
    assert float(cell["mean"]) == pytest.approx(0.2)  # (0.1 + 0.3) / 2
    assert float(cell["std"]) == pytest.approx(math.sqrt(0.02))
    md = (out / "tables.md").read_text()
    assert "dqn-er, task x policy matrix (reward per step; runs: 2):" in md
    assert "| after S2 | 0.600 ± 0.141 | 0.550 ± 0.141 | 0.200 ± 0.141 |" in md
    assert "| untrained | 0.100 ± 0.141 |" in md


def test_matrix_table_leaves_unevaluated_cells_out(tmp_path: Path) -> None:
    grid: list[list[float | None]] = [row[:] for row in MATRIX]
    grid[0][2] = None
    write_run(tmp_path / "run", results_doc("gem", 1, [1, 2, 3], [1, 2, 3], 2, matrix=grid))
    make_report([tmp_path / "run"], tmp_path / "out", figures=False)
    md = (tmp_path / "out" / "tables.md").read_text()
    assert "| untrained | 0.000 | 0.100 | – |" in md


def test_same_preset_on_two_schedules_is_not_averaged(tmp_path: Path) -> None:
    write_run(tmp_path / "a", results_doc("qtable", 1, [1, 2, 3], [1, 2, 3]))
    doc = results_doc("qtable", 2, [5, 5], [5, 5], tracks=("straight", "straight"))
    doc["subtasks"][1]["overrides"] = {"scene": "inverted"}
    write_run(tmp_path / "b", doc)
    report = make_report([tmp_path], tmp_path / "out", figures=False)
    labels = sorted(g.label for g in report.groups)
    assert labels == [
        "qtable [straight > straight (scene=inverted)]",
        "qtable [straight > zero > slalom]",
    ]
    md = (tmp_path / "out" / "tables.md").read_text()
    # under its schedule's heading a group is named without the schedule; the Runs table,
    # which lists every schedule's runs together, keeps the whole label
    schedule_part, runs_part = md.split("\n## Runs\n")
    assert "| qtable | 1 |" in schedule_part
    assert "[straight" not in schedule_part
    assert "| qtable [straight > zero > slalom] | 1 |" in runs_part


def test_summarize() -> None:
    assert summarize([]).mean is None
    s = summarize([1.0, None, 3.0])
    assert (s.n, s.mean) == (2, 2.0)
    assert s.std == pytest.approx(math.sqrt(2.0))


def test_running_mean_is_causal() -> None:
    from trackshift.report.figures import running_mean

    assert running_mean([1.0, 2.0, 3.0, 4.0], window=2).tolist() == [1.0, 1.5, 2.5, 3.5]
    assert running_mean([]).size == 0


def test_the_interval_table_compares_each_preset_with_dqn_er(tmp_path: Path) -> None:
    root = tmp_path / "runs"
    shift = {"dqn-er": 0.0, "dqn-agem": 0.05}  # A-GEM's final row is higher in every run
    for preset, up in shift.items():
        for seed in (1, 2, 3):
            grid = [row[:] for row in MATRIX]
            grid[3] = [v + up + 0.01 * seed for v in grid[3]]  # the final row varies by seed
            write_run(root / preset / f"seed{seed}", results_doc(
                preset, seed, [300, 200, 100], [40, 30, 20], schema=2, matrix=grid))  # fmt: skip
    out = tmp_path / "report"
    make_report([root], out, figures=False)
    md = (out / "tables.md").read_text()
    assert "### Over runs: interquartile mean [95% interval]" in md
    final = {p: [transfer_metrics(g)["final_average"] for g in (
        [[*MATRIX[:3], [v + up + 0.01 * s for v in MATRIX[3]]] for s in (1, 2, 3)])]
        for p, up in shift.items()}  # fmt: skip
    # Three runs: the IQM cuts nothing, so it is the mean; A-GEM's every run beats dqn-er's.
    section = md.split("### Over runs")[1].split("###")[0].splitlines()
    agem = next(line for line in section if line.startswith("| dqn-agem | 3 |"))
    assert f"{np.mean(final['dqn-agem']):.4f} [" in agem
    assert "| 1.00 [1.00, 1.00] |" in agem
    er = next(line for line in section if line.startswith("| dqn-er | 3 |"))
    assert f"{np.mean(final['dqn-er']):.4f} [" in er and er.count("–") == 4  # no comparison


def test_a_run_of_one_sub_task_is_reported_without_forgetting(tmp_path: Path) -> None:
    # one sub-task: the matrix is complete but forgetting is undefined (None), which the
    # interval table leaves out rather than failing on
    doc = results_doc("dqn-er", 1, [300], [40], schema=2, matrix=[[-0.7], [0.3]],
                      tracks=("straight",))  # fmt: skip
    write_run(tmp_path / "runs" / "single", doc)
    out = tmp_path / "report"
    make_report([tmp_path / "runs"], out, figures=False)
    md = (out / "tables.md").read_text()
    row = next(line for line in md.splitlines() if line.startswith("| dqn-er | 1 | 0.3000 ["))
    assert row.endswith("| – |")  # no mean forgetting to take an IQM of


def test_the_interval_table_gives_each_preset_s_iqm_minus_dqn_er_s(tmp_path: Path) -> None:
    def grid(final: list[float]) -> list[list[float | None]]:
        return [[0.0, 0.0, 0.0], [0.4, 0.0, 0.0], [0.4, 0.4, 0.0], final]

    root = tmp_path / "runs"
    # final averages: dqn-er 0.3 and 0.2; dqn-gem 0.1 and 0.1 (IQM of two values: their mean)
    for seed, final in ((1, [0.3, 0.3, 0.3]), (2, [0.2, 0.2, 0.2])):
        er = results_doc("dqn-er", seed, [1, 1, 1], [1, 1, 1], schema=2, matrix=grid(final))
        gem = results_doc("dqn-gem", seed, [1, 1, 1], [1, 1, 1], schema=2,
                          matrix=grid([0.1, 0.1, 0.1]))  # fmt: skip
        write_run(root / f"er{seed}", er)
        write_run(root / f"gem{seed}", gem)
    make_report([root], tmp_path / "report", figures=False)
    md = (tmp_path / "report" / "tables.md").read_text()
    row = next(line for line in md.splitlines() if line.startswith("| dqn-gem | 2 | 0.1000 ["))
    cells = [c.strip() for c in row.strip("|").split("|")]
    # 0.1 - 0.25; resampling dqn-er's two runs spans 0.1 - 0.3 .. 0.1 - 0.2
    assert cells[3].startswith("-0.1500 [-0.2000, -0.1000]")
    assert cells[4].startswith("0.00 [0.00, 0.00]")  # never better than a dqn-er run


def test_the_command_prints_the_interval_table(
    runs_root: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    from trackshift.report.make import main

    assert main([str(runs_root), "--out", str(tmp_path / "report"), "--no-figures"]) == 0
    printed = capsys.readouterr().out
    assert "### Over runs: interquartile mean [95% interval]" in printed
    # the /2 dqn-er run has a matrix; the /1 Q-table runs have none: a row of no scores
    table = [line for line in printed.splitlines() if line.startswith("| ")]
    assert [line.split("|")[1].strip() for line in table[2:]] == ["dqn-er", "qtable"]
    assert table[2].startswith("| dqn-er | 1 | ") and table[3].startswith("| qtable | 0 | –")


def _with_learner(run_dir: Path, learner: dict[str, object]) -> Path:
    cfg = json.loads((run_dir / "config.json").read_text())
    (run_dir / "config.json").write_text(json.dumps({**cfg, "learner": learner}))
    return run_dir


def test_runs_of_one_preset_with_other_learner_settings_are_not_averaged(tmp_path: Path) -> None:
    from trackshift.report.tables import group_runs

    def run(name: str, seed: int, learner: dict[str, object]) -> Path:
        doc = results_doc("dqn-ewc", seed, [3.0, 2.0, 1.0], [4.0, 3.0, 2.0])
        return _with_learner(write_run(tmp_path / name, doc), learner)

    run("a1", 1, {"lr": 0.001, "ewc_lambda": 10.0})
    run("a2", 2, {"lr": 0.001, "ewc_lambda": 10.0, "recognise": False})  # a newer build's field
    run("b1", 1, {"lr": 0.001, "ewc_lambda": 100.0})
    # a field before it existed ran as its default: b1 is announced, as b2 says it is
    run("b2", 2, {"lr": 0.001, "ewc_lambda": 100.0, "boundaries": "announced"})
    run("c1", 1, {"lr": 0.001, "ewc_lambda": 100.0, "boundaries": "none"})
    run("c2", 2, {"lr": 0.001, "ewc_lambda": 100.0, "boundaries": "detected"})
    run("d1", 1, {"lr": 0.001})  # a method key it does not hold has no known default
    runs, skipped = load_runs([tmp_path])
    assert not skipped and len(runs) == 7
    groups = {g.label: sorted(r.path.name for r in g.runs) for g in group_runs(runs)}
    assert groups == {
        'dqn-ewc (boundaries="announced", ewc_lambda=10.0)': ["a1", "a2"],
        'dqn-ewc (boundaries="announced", ewc_lambda=100.0)': ["b1", "b2"],
        'dqn-ewc (boundaries="detected", ewc_lambda=100.0)': ["c2"],
        'dqn-ewc (boundaries="none", ewc_lambda=100.0)': ["c1"],
        'dqn-ewc (boundaries="announced", ewc_lambda=(absent))': ["d1"],
    }
    # one setting for all of them: one group under the preset's name
    one = [r for r in runs if r.path.name in ("a1", "a2")]
    assert [g.label for g in group_runs(one)] == ["dqn-ewc"]
