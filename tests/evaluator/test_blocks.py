"""Evaluations that resolve small differences: a matrix cell run as blocks on freshly seeded envs
(with a standard error), the evaluation envs' varied starts, a setting the schedule revisits
evaluated once, and the settings refused at config time."""

from __future__ import annotations

import json
import math
import re
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from protocol.messages import EvalResult
from services.common import statefile
from services.common.config_file import ConfigError
from services.evaluator.metrics import PhaseStats
from services.evaluator.plan import Cell, CellResult, EvalPlan, eval_seed
from services.evaluator.settings import resolve
from services.evaluator.transfer import transfer_metrics
from tests.evaluator.fakes import Rig, StubSimulator, announce, feed_train_frame, subtask_event
from tests.streams import frame_stream as train_stream
from trackshift.report.runs import check_results

SEED = 5
INVERTED = {"scene": "inverted"}


def document(subtasks: list[dict[str, Any]], eval_steps: int = 24, **evaluator: Any) -> Any:
    return {
        "experiment": {"run_id": "blocks", "preset": "qtable", "seed": SEED,
                       "eval_steps": eval_steps, "schedule": "here"},
        "schedules": {"here": {"subtasks": subtasks}},
        "evaluator": {"record": False, "curve_steps": 0, **evaluator},
    }  # fmt: skip


def two(steps: int = 12) -> list[dict[str, Any]]:
    return [{"track": "straight", "steps": steps}, {"track": "zero", "steps": steps}]


def revisiting(steps: int = 12) -> list[dict[str, Any]]:
    """default -> inverted -> default again: column 2 is column 0's setting."""
    return [
        {"track": "straight", "steps": steps},
        {"track": "straight", "steps": steps, "overrides": INVERTED},
        {"track": "straight", "steps": steps},
    ]


def train_all(rig: Rig, steps: tuple[int, ...]) -> None:
    """The whole training stream, its events and every policy's announcement, evaluating nothing
    yet: the evaluations are then run by the test, in the plan's order."""
    core = rig.core
    facts = core.settings.schedule
    assert facts is not None
    rig.serve(announce(0, 0, -1, "initial"))
    started: set[int] = set()
    for frame in train_stream(SEED, steps):
        feed_train_frame(core, frame, started)
        if frame.subtask_end:
            i = frame.subtask
            rig.serve(announce(i + 1, facts.end_step(i), i, "subtask_end"))
    core.on_subtask_event(subtask_event(facts, "schedule_done"))


def finished_results(rig: Rig) -> dict[str, Any]:
    rig.run_evaluations()
    assert rig.core.finished
    path = rig.core.finish()
    results: dict[str, Any] = json.loads(Path(path).read_text())
    return results


# -- settings -------------------------------------------------------------------------------
def test_the_defaults_leave_one_block_and_the_settings_own_starts() -> None:
    s = resolve(document(two()))
    assert (s.eval_blocks, s.eval_start_offset, s.eval_start_heading_deg, s.curve_window) == (
        1, 0.0, 0.0, 500)  # fmt: skip
    assert s.eval_overrides() == {}


@pytest.mark.parametrize(
    ("evaluator", "field", "says"),
    [
        ({"eval_blocks": 5}, "[evaluator].eval_blocks", "must divide [experiment].eval_steps (24)"),
        ({"eval_blocks": 0}, "[evaluator].eval_blocks", "an integer in 1.."),
        ({"eval_blocks": 2.0}, "[evaluator].eval_blocks", "an integer"),
        ({"eval_start_offset": 0.5}, "[evaluator].eval_start_offset", "a number in 0..0.01"),
        ({"eval_start_offset": -0.001}, "[evaluator].eval_start_offset", "a number in 0..0.01"),
        ({"eval_start_heading_deg": True}, "[evaluator].eval_start_heading_deg", "a number"),
        ({"eval_start_heading_deg": math.nan}, "[evaluator].eval_start_heading_deg", "0..30"),
        ({"curve_window": 0}, "[evaluator].curve_window", "an integer in 1.."),
        ({"eval_block": 2}, "[evaluator].eval_block", "unknown key"),
    ],
)
def test_bad_evaluator_settings_are_refused_naming_the_field(
    evaluator: dict[str, Any], field: str, says: str
) -> None:
    with pytest.raises(ConfigError, match="^" + re.escape(field)) as e:
        resolve(document(two(), **evaluator))
    assert says in str(e.value)


# -- blocks ---------------------------------------------------------------------------------
def blocks_run(tmp_path: Path, eval_steps: int, blocks: int, **evaluator: Any) -> Rig:
    rig = Rig(resolve(document(two(), eval_steps, eval_blocks=blocks, **evaluator)), tmp_path,
              sim=StubSimulator(seeded=True, episode_len=5))  # fmt: skip
    rig.core.start()
    train_all(rig, (12, 12))
    return rig


def test_a_cell_runs_as_blocks_each_on_a_fresh_env_with_a_seed_of_its_own(
    tmp_path: Path,
) -> None:
    rig = blocks_run(tmp_path, 24, 4)
    results = finished_results(rig)
    opened = rig.sim.opened()
    assert len(opened) == 3 * 2 * 4  # rows x columns x blocks, each env opened once
    seeds: dict[tuple[int, int], set[int]] = {}
    for r in opened:
        cell = r.env.removeprefix("eval-")  # r{row}-c{column}[-b{block}]
        parts = cell.split("-")
        column, block = int(parts[1][1:]), int(parts[2][1:]) if len(parts) > 2 else 0
        seeds.setdefault((column, block), set()).add(r.seed)
    # Every row of a column gets the same block seeds; block 0's is the unblocked one.
    assert all(len(v) == 1 for v in seeds.values())
    assert seeds[(0, 0)] == {SEED * 1009} and seeds[(1, 0)] == {SEED * 1009 + 1}
    assert len({next(iter(v)) for v in seeds.values()}) == 8
    closed = [r.env for r in rig.sim.requests if r.op == "close"]
    assert sorted(closed) == sorted(r.env for r in opened)

    blocks, se, matrix = results["matrix_blocks"], results["matrix_se"], results["matrix"]
    assert matrix["eval_blocks"] == 4 and matrix["block_steps"] == 6
    assert matrix["eval_steps"] == 24
    for r in range(3):
        for c in range(2):
            values = blocks[r][c]
            assert len(values) == 4
            want = float(np.std(values, ddof=1) / 2.0)
            assert se[r][c] == pytest.approx(want, rel=1e-12, abs=1e-15)
            # Equal blocks: the cell's value is their mean, its sum theirs times the steps.
            assert matrix["reward_per_step"][r][c] == pytest.approx(np.mean(values))
            assert matrix["sum_reward"][r][c] == pytest.approx(6 * sum(values))
    assert any(s > 0 for row in se for s in row)  # the blocks' envs do differ
    own = [s["last_policy"] for s in results["subtasks"]]
    assert [p["eval_steps"] for p in own] == [24, 24]
    assert [p["steps"] for p in own] == [24, 24]


def test_block_zero_is_the_evaluation_without_blocks(tmp_path: Path) -> None:
    blocked = finished_results(blocks_run(tmp_path / "a", 24, 4))
    single = finished_results(blocks_run(tmp_path / "b", 6, 1))
    assert single["matrix_se"] == [[None, None]] * 3
    for r in range(3):
        for c in range(2):
            assert single["matrix_blocks"][r][c] == [single["matrix"]["reward_per_step"][r][c]]
            assert blocked["matrix_blocks"][r][c][0] == single["matrix_blocks"][r][c][0]


def test_the_own_policy_is_published_once_all_its_blocks_are_in(tmp_path: Path) -> None:
    rig = blocks_run(tmp_path, 24, 4, matrix=False)
    rig.core.start_next()
    rig.pump()
    assert rig.core.plan.partial[(1, 0)].blocks and not rig.of_type(EvalResult)
    results = finished_results(rig)
    published = rig.of_type(EvalResult)
    assert [(e.subtask, e.eval_steps) for e in published] == [(0, 24), (1, 24)]
    assert [e.reward_per_step for e in published] == [
        s["last_policy"]["reward_per_step"] for s in results["subtasks"]
    ]


def test_the_evaluation_envs_start_varied_on_top_of_their_setting(tmp_path: Path) -> None:
    subtasks = [{"track": "straight", "steps": 12, "overrides": {"motor_gains": [1.0, 0.5]}}]
    doc = document(subtasks, 12, eval_start_offset=0.005, eval_start_heading_deg=10,
                   matrix=False)  # fmt: skip
    rig = Rig(resolve(doc), tmp_path)
    rig.core.start()
    train_all(rig, (12,))
    results = finished_results(rig)
    (opened,) = rig.sim.opened()
    assert opened.overrides == {"motor_gains": [1.0, 0.5], "start_offset": 0.005,
                                "start_heading_deg": 10.0}  # fmt: skip
    # The setting itself is the sub-task's, as the schedule has it.
    assert results["settings"][0]["overrides"] == {"motor_gains": [1.0, 0.5]}
    assert results["matrix"]["eval_overrides"] == {"start_offset": 0.005,
                                                   "start_heading_deg": 10.0}  # fmt: skip


def test_without_varied_starts_the_envs_are_the_settings_own(tmp_path: Path) -> None:
    rig = blocks_run(tmp_path, 6, 1)
    rig.run_evaluations()
    assert {str(r.overrides) for r in rig.sim.opened()} == {"{}"}


# -- a revisited setting --------------------------------------------------------------------
@pytest.mark.parametrize("matrix", [True, False])
def test_a_revisited_setting_is_evaluated_once_and_reported_for_every_column(
    tmp_path: Path, matrix: bool
) -> None:
    rig = Rig(resolve(document(revisiting(), 12, eval_blocks=2, matrix=matrix)), tmp_path,
              sim=StubSimulator(seeded=True))  # fmt: skip
    rig.core.start()
    train_all(rig, (12, 12, 12))
    results = finished_results(rig)

    envs = [r.env for r in rig.sim.opened()]
    assert not any("-c2" in e for e in envs)  # column 2 is column 0's evaluation
    cells = {e.removeprefix("eval-").split("-b")[0] for e in envs}
    want = {f"r{r}-c{c}" for r in range(4) for c in (0, 1)} if matrix else {
        "r1-c0", "r2-c1", "r3-c0"}  # fmt: skip
    assert cells == want
    assert results["setting_of_column"] == [0, 1, 0]
    assert [s["overrides"] for s in results["settings"]] == [{}, INVERTED, {}]
    for name in ("reward_per_step", "sum_reward", "line_losses"):
        grid = results["matrix"][name]
        assert all(row[2] == row[0] for row in grid)
    for name in ("matrix_se", "matrix_blocks"):
        assert all(row[2] == row[0] for row in results[name])

    # Every sub-task has its own policy's evaluation; the revisit's is policy 3 on column 0.
    subs = results["subtasks"]
    assert [s["last_policy"]["policy_version"] for s in subs] == [1, 2, 3]
    rps = results["matrix"]["reward_per_step"]
    assert [s["last_policy"]["reward_per_step"] for s in subs] == [rps[1][0], rps[2][1], rps[3][0]]
    published = rig.of_type(EvalResult)
    assert sorted((e.subtask, e.policy_version) for e in published) == [(0, 1), (1, 2), (2, 3)]
    assert {e.subtask: e.reward_per_step for e in published} == {
        i: s["last_policy"]["reward_per_step"] for i, s in enumerate(subs)
    }
    assert next(e for e in published if e.subtask == 2).setting == {"track": "straight",
                                                                     "overrides": {}}  # fmt: skip
    assert check_results(results) == 3  # the report reads it
    if matrix:
        assert results["transfer"] == transfer_metrics(rps)
    else:
        assert results["transfer"] is None


def test_settings_equal_as_plain_data_are_one_setting() -> None:
    plan = EvalPlan(10)
    plan.add_setting(0, {"track": "zero", "overrides": {"motor_gains": (1.0, 0.5)}})
    plan.add_setting(2, {"track": "zero", "overrides": {"motor_gains": [1, 0.5]}})
    assert plan.first_of(2) is None  # column 1 unknown: it may be the first
    plan.add_setting(1, {"track": "zero", "overrides": {"motor_gains": [0.5, 1.0]}})
    assert [plan.first_of(c) for c in range(3)] == [0, 1, 0]


# -- resumed ---------------------------------------------------------------------------------
def comparable(results: dict[str, Any]) -> dict[str, Any]:
    results.pop("timing")
    return results


def test_a_cell_interrupted_between_and_within_blocks_resumes_bit_for_bit(
    tmp_path: Path,
) -> None:
    whole = comparable(finished_results(blocks_run(tmp_path / "whole", 24, 4)))

    a = blocks_run(tmp_path / "cut", 24, 4)
    for _ in range(2):  # two blocks of the first cell done
        a.core.start_next()
        a.pump()
    a.core.start_next()
    a.pump(limit=4)  # and the third under way
    assert a.core.job is not None and len(a.core.plan.partial[(1, 0)].blocks) == 2
    a.core.checkpoint()

    b = Rig(a.core.settings, tmp_path / "cut", sim=StubSimulator(seeded=True, episode_len=5))
    assert b.core.start()
    assert len(b.core.plan.partial[(1, 0)].blocks) == 2 and not b.core.plan.started
    facts = b.core.settings.schedule
    assert facts is not None
    b.serve(announce(0, 0, -1, "initial"))  # the learner announces its policies again
    for i in range(2):
        b.serve(announce(i + 1, facts.end_step(i), i, "subtask_end"))
    b.core.start_next()
    assert b.core.cell is not None and b.core.cell.block == 2  # the block that ran, again
    assert comparable(finished_results(b)) == whole
    assert len(b.sim.opened()) == 3 * 2 * 4 - 2  # the blocks done before are not run again


def test_a_state_file_of_other_blocks_is_refused(tmp_path: Path) -> None:
    a = blocks_run(tmp_path, 24, 4)
    a.core.checkpoint()
    other = resolve(document(two(), 24, eval_blocks=2))
    with pytest.raises(statefile.StateFileError, match="eval_blocks is 4, this evaluator's 2"):
        Rig(other, tmp_path).core.start()


def test_a_plan_whose_cells_do_not_fit_its_blocks_is_refused() -> None:
    plan = EvalPlan(8, eval_blocks=2)
    plan.add_setting(0, {"track": "straight", "overrides": {}})
    plan.add_policy(1, 1)
    cell = plan.next()
    assert cell == Cell(1, 1, 0, 4, block=0)
    plan.record(cell, PhaseStats(1.0, 4, 1), [0, 4] + [0] * 7)
    data = plan.to_data()
    assert EvalPlan.from_data(data).to_data() == data
    data["eval_blocks"] = 1  # a partial cell of one block of one is not partial
    with pytest.raises(ValueError, match="1 of 1 blocks"):
        EvalPlan.from_data(data)
    data["eval_blocks"] = 3  # 8 steps do not split into 3
    with pytest.raises(ValueError, match="do not divide"):
        EvalPlan.from_data(data)
    result = plan.partial[(1, 0)].to_data()
    result["stats"]["steps"] = 5
    with pytest.raises(ValueError, match="not summing"):
        CellResult.from_data(result)
    with pytest.raises(ValueError, match="not its next"):
        plan.record(Cell(1, 1, 0, 4, block=0), PhaseStats(), [0] * 9)


def test_block_seeds_are_distinct_and_block_zero_keeps_the_columns() -> None:
    cells = [Cell(1, 1, c, 5, block=b) for c in range(4) for b in range(8)]
    seeds = [eval_seed(SEED, cell) for cell in cells]
    assert len(set(seeds)) == len(seeds)
    assert [eval_seed(SEED, Cell(2, 7, c, 5)) for c in range(4)] == [SEED * 1009 + c
                                                                     for c in range(4)]  # fmt: skip
    assert all(0 <= s < 2**63 for s in seeds)
