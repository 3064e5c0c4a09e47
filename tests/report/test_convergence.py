"""Hold steps (steps until the line was first kept for HOLD_STEPS steps) from training episodes."""

from __future__ import annotations

from pathlib import Path

from tests.report.fakes import results_doc, write_run
from trackshift.report.convergence import PhaseHold, phase_holds
from trackshift.report.make import make_report
from trackshift.report.runs import Episode


def _ep(subtask: int, start: int, length: int, end: str = "terminated") -> Episode:
    return Episode(subtask, 0, start, length, 0.0, end)


def test_hold_step_counts_from_the_phase_onset_and_losses_before_it() -> None:
    episodes = [
        _ep(0, 0, 30),
        _ep(0, 30, 70),
        _ep(0, 100, 400, "truncated"),  # not a line loss
        _ep(0, 500, 1500, "truncated"),  # kept the line 1,000 steps at step 1,500
        _ep(0, 2000, 5, "terminated"),  # after the hold: not counted
        _ep(1, 2100, 40),
        _ep(1, 2140, 2000, "truncated"),
    ]
    got = phase_holds(episodes, [0, 2100], hold=1000)
    assert got == [PhaseHold(1500, 2), PhaseHold(1040, 1)]


def test_a_phase_that_never_held_has_no_hold_step_and_all_its_losses() -> None:
    episodes = [_ep(0, 0, 999), _ep(0, 999, 10), _ep(1, 1009, 1000, "truncated")]
    got = phase_holds(episodes, [0, 1009], hold=1000)
    assert got == [PhaseHold(None, 2), PhaseHold(1000, 0)]


def test_table_counts_runs_that_held(tmp_path: Path) -> None:
    # the fakes' episodes are 20-83 steps long: nothing holds for 1,000 steps
    write_run(tmp_path / "a", results_doc("dqn-er", 1, [1, 2, 3], [1, 2, 3], 2))
    out = tmp_path / "out"
    make_report([tmp_path], out, figures=False)
    md = (out / "tables.md").read_text()
    assert "### Steps to keep the line for 1,000 steps" in md
    never = "– (held in 0 of 1)"
    assert f"| dqn-er | 1 | {never} | {never} | {never} | 10.0 |" in md
    # a second seed that held in every phase (train_steps 1,000 a phase in the fakes)
    b = write_run(tmp_path / "b", results_doc("dqn-er", 2, [1, 2, 3], [1, 2, 3], 2))
    rows = ["subtask,episode,start_step,length,return,end", "0,0,0,50,-1.0,terminated"]
    rows += [f"{t},{t + 1},{t * 1000 + 50 * (t == 0)},1000,5.0,truncated" for t in range(3)]
    (b / "episodes.csv").write_text("\n".join(rows) + "\n")
    make_report([tmp_path], out, figures=False)
    md = (out / "tables.md").read_text()
    assert "| dqn-er | 2 | 1050 (held in 1 of 2) | 1000 (held in 1 of 2) |" in md
