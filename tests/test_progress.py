"""``up``'s progress display and closing summary: plain lines off a terminal (one per period, no
control codes, "starting services" before the first step), bars with totals on one, the
evaluation steps an experiment will run, and forgetting, BWT and the next commands."""

from __future__ import annotations

import io
from pathlib import Path
from typing import Any

from services.common.config_file import check_document
from trackshift.experiment import resolve_experiment
from trackshift.run.progress import (
    PLAIN_PERIOD_S,
    STARTING,
    ProgressView,
    Status,
    Totals,
    summary_lines,
    totals_of,
)

TOTALS = Totals((100, 300), ("straight", "zero"), 100)


class Clock:
    def __init__(self) -> None:
        self.now = 0.0

    def __call__(self) -> float:
        return self.now


def view(tty: bool) -> tuple[ProgressView, io.StringIO, Clock]:
    out, clock = io.StringIO(), Clock()
    return ProgressView(TOTALS, out, tty=tty, clock=clock), out, clock


def test_plain_lines_say_starting_once_then_one_line_a_period_with_totals_and_eta() -> None:
    v, out, clock = view(tty=False)
    v.update(Status(0, 0, 0, started=False))
    v.update(Status(0, 0, 0, started=False))
    v.update(Status(50, 0, 0, epsilon=0.5, rate=10.0, recent_return=2.0))
    clock.now = 1.0
    v.update(Status(60, 0, 0))  # within the period: nothing
    clock.now = PLAIN_PERIOD_S
    v.update(Status(250, 1, 0))
    lines = out.getvalue().splitlines()
    assert lines[0] == f"{STARTING} ..."
    assert lines[1] == ("sub-task 1/2 straight: 50/100 (50%), overall 10%, ETA ?, eps 0.500, "
                        "10 steps/s, recent return 2.00, evaluations 0/2")  # fmt: skip
    # 200 steps in 10 s since the first line; 250 of 500 left: 12.5 s.
    assert lines[2] == "sub-task 2/2 zero: 150/300 (50%), overall 50%, ETA 0m12s, evaluations 0/2"
    assert len(lines) == 3
    assert "\r" not in out.getvalue() and "\x1b" not in out.getvalue()


def test_after_training_the_phase_is_the_evaluation() -> None:
    v, out, _ = view(tty=False)
    v.update(Status(400, 1, 40, evals=1, epsilon=0.1, training_done=True))
    assert out.getvalue() == ("evaluation: 40/100 (40%), overall 88%, ETA ?, evaluations 1/2\n")


def test_on_a_terminal_two_bars_with_their_totals() -> None:
    v, out, _ = view(tty=True)
    v.update(Status(50, 0, 0, epsilon=0.5))
    v.update(Status(150, 1, 0, epsilon=0.5))
    v.close()
    text = out.getvalue()
    assert "sub-task 1/2 straight" in text and "50/100" in text
    assert "sub-task 2/2 zero" in text and "50/300" in text
    assert "overall" in text and "150/500" in text


def test_the_totals_count_the_matrix_and_the_learning_curve() -> None:
    doc: dict[str, Any] = {
        "experiment": {"preset": "qtable", "seed": 1, "eval_steps": 10, "schedule": "here"},
        "schedules": {"here": {"subtasks": [
            {"track": "straight", "steps": 300}, {"track": "zero", "steps": 200},
            {"track": "straight", "steps": 100}]}},  # a setting met again: evaluated once
        "learner": {"snapshot_period": 250},
        "evaluator": {"curve_steps": 7},
    }  # fmt: skip
    t = totals_of(resolve_experiment(check_document(doc)))
    assert t.subtask_steps == (300, 200, 100) and t.tracks == ("straight", "zero", "straight")
    # 4 policies x 2 settings x 10 steps, and snapshots at 250 and 500 of 7 steps each.
    assert t.eval_steps == 4 * 2 * 10 + 2 * 7


def test_the_summary_gives_forgetting_bwt_and_the_next_commands(tmp_path: Path) -> None:
    results = {
        "subtasks": [{"index": 0, "track": "straight"}, {"index": 1, "track": "slalom"}],
        "transfer": {"forgetting": [0.125, None], "mean_forgetting": 0.125,
                     "backward_transfer": -0.125, "final_average": 0.25},
    }  # fmt: skip
    lines = summary_lines(results, tmp_path)
    assert lines[0].endswith(": S1 straight +0.125")
    assert lines[1] == ("mean forgetting +0.125, backward transfer (BWT) -0.125, "
                        "final average 0.250")  # fmt: skip
    assert lines[2:] == ["next:", f"  trackshift report {tmp_path}",
                         f"  trackshift view {tmp_path}",
                         f"  trackshift play {tmp_path} --track slalom"]  # fmt: skip
    without = summary_lines({"subtasks": results["subtasks"]}, tmp_path)
    assert without[0] == "forgetting and BWT: not measured ([evaluator].matrix = false)"
