"""A run's recording against docs/RECORDINGS.md: every entity the guide documents is in the file a
tiny run writes (read with Rerun's own reader), nothing undocumented is, each top-down view has
its track, and the layout is sent once. The guide's tables are parsed, so they cannot drift from
the file."""

from __future__ import annotations

import logging
import re
from pathlib import Path
from typing import Any

import pytest

from services.common.config_file import check_document
from services.common.track_lines import read_line
from services.evaluator import blueprint as bp
from services.evaluator.plan import EvalPlan
from tests.evaluator.test_recording import _write_tiny
from trackshift.experiment import resolve_experiment
from trackshift.run.inproc import InProcessRun
from trackshift.tools.rrd import read_contents

GUIDE = Path(__file__).resolve().parents[2] / "docs" / "RECORDINGS.md"
EVERY_RUN = "### Every run"
CURVES = "### Learning curves (periodic snapshots)"

TRACKS = ("straight", "zero")
ROOTS = [f"eval/{p}/{s}" for p in ("untrained", "after_s1", "after_s2")
         for s in ("s1_straight", "s2_zero")]  # fmt: skip
"""The evaluations of the run below: three policies (untrained, after each sub-task) on the two
settings."""


def documented(section: str) -> list[str]:
    """The entity paths of one table of the guide (its first column), braces expanded."""
    text = GUIDE.read_text(encoding="utf-8")
    assert section in text, f"{GUIDE.name} has no {section!r}"
    body = text.split(section, 1)[1].split("\n#", 1)[0]
    paths: list[str] = []
    for line in body.splitlines():
        cells = line.split("|")
        if len(cells) < 3 or not cells[1].strip().startswith("`"):
            continue
        for path in re.findall(r"`([^`]+)`", cells[1]):
            group = re.search(r"\{([^}]+)\}", path)
            options = group.group(1).split(",") if group else [""]
            paths += [path.replace(group.group(0), o) if group else path for o in options]
    assert paths, f"no entity paths in {section!r}"
    return paths


def pattern(path: str) -> re.Pattern[str]:
    """A documented path as a regex: a ``<placeholder>`` is one path part."""
    parts = re.split(r"(<[^>]+>)", path)
    return re.compile("".join("[^/]+" if p.startswith("<") else re.escape(p) for p in parts))


def present(contents: Any) -> set[str]:
    """Every entity with data, temporal or static, but Rerun's own properties."""
    return {e for e in set(contents.rows) | contents.static if not e.startswith("__")}


def tiny_run(run_dir: Path) -> InProcessRun:
    doc: dict[str, Any] = {
        "experiment": {"run_id": "rec-run", "preset": "qtable", "seed": 2, "eval_steps": 8,
                       "schedule": "here"},
        "schedules": {"here": {"subtasks": [{"track": t, "steps": 30} for t in TRACKS]}},
        "evaluator": {"record": True, "eval_blocks": 2},
    }  # fmt: skip
    exp = resolve_experiment(check_document(doc))
    return InProcessRun(exp, run_dir, 1000, logging.getLogger("test.recording"))


@pytest.mark.timeout(240)
def test_a_runs_recording_holds_every_documented_entity_and_only_those(tmp_path: Path) -> None:
    tiny_run(tmp_path).run()
    (rrd,) = sorted((tmp_path / "recordings").glob("*.rrd"))
    contents = read_contents(rrd)
    have = present(contents)
    every_run = documented(EVERY_RUN)

    for path in every_run:
        if "<policy>/<setting>" in path:
            # Every evaluation of the run has each of its documented entities.
            for root in ROOTS:
                entity = path.replace("eval/<policy>/<setting>", root)
                assert entity in have, f"{entity} (documented as {path}) is not in the file"
        else:
            assert any(pattern(path).fullmatch(e) for e in have), f"{path}: not in the file"
    documented_anywhere = [pattern(p) for p in every_run + documented(CURVES)]
    undocumented = sorted(e for e in have if not any(p.fullmatch(e) for p in documented_anywhere))
    assert not undocumented, f"in the file, not in {GUIDE.name}: {undocumented}"

    # The track of every top-down view, from the simulator's centre line in the run directory.
    for root in ROOTS:
        assert f"{root}/topdown/track" in contents.static
    for track in TRACKS:
        line = read_line(tmp_path, track)
        assert line is not None and len(line) > 10
    assert contents.blueprints == 1
    # Training on `step`, evaluations on their own `eval_step`; blocks one after the other.
    assert contents.timelines[bp.TRAIN_REWARD] == {"step", "sim_time"}
    assert contents.rows[bp.TRAIN_REWARD] == 30 * len(TRACKS)
    for root in ROOTS:
        assert contents.timelines[f"{root}/reward"] == {"eval_step"}
        assert contents.rows[f"{root}/reward"] == 8  # two blocks of 4 steps


@pytest.mark.timeout(60)
def test_the_guides_curve_entities_are_those_the_recorder_writes(tmp_path: Path) -> None:
    # No learner snapshots periodically in a tiny run: the recorder's own calls write them.
    path = tmp_path / "run.rrd"
    _write_tiny(path)
    have = present(read_contents(path))
    for doc_path in documented(CURVES):
        assert any(pattern(doc_path).fullmatch(e) for e in have), f"{doc_path}: not written"


def test_tabs_follow_the_schedule_and_name_what_they_show() -> None:
    plan = EvalPlan(eval_steps=10)
    settings = [("straight", {}), ("zero", {}), ("slalom", {"scene": "inverted"}), ("straight", {})]
    for i, (track, overrides) in enumerate(settings):
        plan.add_setting(i, {"track": track, "overrides": overrides})
    tabs = bp.schedule_tabs(plan, len(settings))
    assert [t.label for t in tabs] == ["untrained (v0)", "after S1 straight", "after S2 zero",
                                       "after S3 slalom", "after S4 straight"]  # fmt: skip
    # The revisited straight (S4) is evaluated at its first column only.
    assert [(v.name, v.label) for v in tabs[2].views] == [
        ("after_s2/s1_straight", "on S1 straight"),
        ("after_s2/s2_zero", "on S2 zero"),
        ("after_s2/s3_slalom", "on S3 slalom (scene=inverted)"),
    ]
    # Only each policy's own setting: one view per tab.
    own = EvalPlan(eval_steps=10, matrix=False, settings=dict(plan.settings))
    assert [[v.name for v in t.views] for t in bp.schedule_tabs(own, 4)] == [
        ["after_s1/s1_straight"], ["after_s2/s2_zero"], ["after_s3/s3_slalom"],
        ["after_s4/s1_straight"],
    ]  # fmt: skip
    assert "| 1 | 0 | 0 | no movement |" in bp.actions_legend()
    assert "| 9 | 0.1 | 0.05 | right |" in bp.actions_legend()
