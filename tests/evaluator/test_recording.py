"""RunRecorder: what it writes, what survives a SIGKILL, and `trackshift view`."""

from __future__ import annotations

import os
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

from services.evaluator import blueprint as bp
from services.evaluator.recording import RunRecorder
from trackshift.tools import view
from trackshift.tools.rrd import read_contents, repair_recording, verify_recording

REPO = Path(__file__).resolve().parents[2]
EVAL = "after_s1/s1_straight"
LAYOUT = [bp.PolicyTab("after S1 straight", (bp.EvalView(EVAL, "on S1 straight", "straight"),))]


def _image(value: int) -> np.ndarray:
    return np.full((5, 100, 3), value, dtype=np.uint8)


def _values(path: Path, entity: str, timeline: str) -> list[float]:
    """A scalar entity's values in time order."""
    from rerun.chunk import RrdReader

    values: list[float] = []
    steps: list[int] = []
    for chunk in RrdReader(path).stream():
        if chunk.entity_path == f"/{entity}" and not chunk.is_static:
            batch = chunk.to_record_batch()
            steps += batch.column(timeline).to_pylist()
            column = next(n for n in batch.schema.names if n.endswith("scalars"))
            values += [row[0] for row in batch.column(column).to_pylist()]
    return [v for _, v in sorted(zip(steps, values, strict=True))]


def _write_tiny(path: Path, **kwargs: object) -> None:
    """Call every method once or a few times, with known counts."""
    with RunRecorder(path, "run-tiny", camera_every=10, tabs=LAYOUT, **kwargs) as rec:  # type: ignore[arg-type]
        rec.log_track("straight", np.array([[0.0, 0.0], [40.0, 0.0]]))
        rec.log_subtask_boundary(0, 0, "straight")
        for step in range(25):
            rec.log_train_frame(step, 0.2 * step, 0.01 * step, _image(step))
            rec.log_learner_stats(step, 1.0 - 0.001 * step, None if step < 5 else 0.5)
        rec.log_subtask_boundary(25, 1, "zero")
        for episode, end in enumerate((7, 15, 24)):
            rec.log_episode(end, episode, 1.5 * episode, 8)
        for step in range(12):
            x = 0.05 * step if step < 6 else 0.05 * (step - 6)  # step 6: reset to the start
            deviation = None if step == 3 else 37.5
            rec.log_eval_step(EVAL, step, 0.2 * step, _image(9), (x, 0.0, 0.0), deviation, 4, 0.4)
        rec.log_eval_summary(EVAL, [0, 0, 0, 0, 12, 0, 0, 0, 0])
        for step in range(4):
            rec.log_curve_step(3, step, None if step == 2 else 50.0, 0.5)
        rec.log_curve_point(20, 0.5)


@pytest.mark.timeout(120)
def test_every_method_lands_on_its_entity_with_the_expected_rows(tmp_path: Path) -> None:
    path = tmp_path / "recordings" / "run.rrd"
    _write_tiny(path)

    ok, output = verify_recording(path)
    assert ok, output
    contents = read_contents(path)
    assert contents.application_id == "trackshift"
    assert contents.recording_id == "run-tiny"
    e = bp.eval_path
    assert contents.rows == {
        bp.TRAIN_REWARD: 25,
        bp.TRAIN_CAMERA: 3,  # calls 0, 10, 20 with camera_every=10
        bp.TRAIN_EPSILON: 25,
        bp.TRAIN_LOSS: 20,  # no row for loss=None
        bp.TRAIN_SUBTASK: 2,
        bp.TRAIN_SUBTASK_INDEX: 2,
        bp.TRAIN_EPISODE_RETURN: 3,
        bp.TRAIN_EPISODE_LENGTH: 3,
        e(EVAL, "camera"): 12,
        e(EVAL, "topdown/robot"): 12,
        e(EVAL, "topdown/trajectory"): 10,  # none before the first step, none across the reset
        e(EVAL, "deviation"): 11,  # line lost at step 3
        e(EVAL, "action"): 12,
        e(EVAL, "reward"): 12,
        bp.curve_path(bp.CURVE_DEVIATION, 3): 3,  # line lost at step 2
        bp.curve_path(bp.CURVE_REWARD, 3): 4,
        bp.CURVE_REWARD_PER_STEP: 1,
    }
    assert {
        e(EVAL, "topdown/track"),
        e(EVAL, "action_histogram"),
        bp.ACTIONS_LEGEND,
    } <= contents.static
    assert contents.timelines[bp.TRAIN_REWARD] == {"step", "sim_time"}
    assert contents.timelines[bp.TRAIN_EPSILON] == {"step"}
    assert contents.timelines[bp.TRAIN_EPISODE_RETURN] == {"step", "episode"}
    # Evaluations on their own timeline, the learning curve's points on training steps.
    assert contents.timelines[e(EVAL, "camera")] == {"eval_step"}
    assert contents.timelines[bp.curve_path(bp.CURVE_REWARD, 3)] == {"eval_step"}
    assert contents.timelines[bp.CURVE_REWARD_PER_STEP] == {"step"}
    assert contents.blueprints == 1
    assert _values(path, bp.TRAIN_REWARD, "step") == pytest.approx([0.01 * s for s in range(25)])
    # The report's units: deviation (d - W/2)/(W/2) (37.5 px is -0.25), actions 1-9.
    assert _values(path, e(EVAL, "deviation"), "eval_step") == pytest.approx([-0.25] * 11)
    assert _values(path, e(EVAL, "action"), "eval_step") == [5.0] * 12


@pytest.mark.timeout(60)
def test_the_blueprint_is_sent_once_and_tracks_reach_every_view_on_them(tmp_path: Path) -> None:
    path = tmp_path / "run.rrd"
    views = (bp.EvalView("untrained/s1_zero", "on S1 zero", "zero"),
             bp.EvalView("untrained/s2_straight", "on S2 straight", "straight"))  # fmt: skip
    tabs = [bp.PolicyTab("untrained (v0)", views)]
    with RunRecorder(path, "run-bp", tabs=tabs) as rec:
        rec.log_track("zero", np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0]]))
        # An evaluation outside the layout: recorded, its track drawn, no blueprint re-sent.
        rec.log_eval_step("extra/zero", 0, 0.0, _image(1), (0.0, 0.0, 0.0), 40.0, 2, 0.4,
                          track="zero")  # fmt: skip
    contents = read_contents(path)
    assert contents.blueprints == 1
    # Drawn before the evaluation ran (the layout knows its track); none for a track not logged.
    assert {"eval/untrained/s1_zero/topdown/track", "eval/extra/zero/topdown/track"} <= (
        contents.static
    )
    assert "eval/untrained/s2_straight/topdown/track" not in contents.static


@pytest.mark.timeout(60)
def test_rows_are_buffered_until_a_flush(tmp_path: Path) -> None:
    path = tmp_path / "run.rrd"
    rec = RunRecorder(path, "run-buf", flush_every=10**9, flush_interval=None)
    try:
        for step in range(30):
            rec.log_train_frame(step, 0.2 * step, 0.1, None)
        assert bp.TRAIN_REWARD not in read_contents(path).rows
        rec.flush()
        assert read_contents(path).rows[bp.TRAIN_REWARD] == 30
    finally:
        rec.close()
    assert verify_recording(path)[0]


_KILL_SCRIPT = textwrap.dedent(
    """
    import os, signal, sys
    from pathlib import Path
    import numpy as np
    from services.evaluator.recording import RunRecorder
    rec = RunRecorder(Path(sys.argv[1]), "run-killed", camera_every=10, flush_every=500,
                      flush_interval=None)
    image = np.zeros((5, 100, 3), np.uint8)
    for step in range(1200):
        rec.log_train_frame(step, 0.2 * step, 0.25, image)
    os.kill(os.getpid(), signal.SIGKILL)
    """
)


@pytest.mark.timeout(120)
def test_a_sigkilled_run_leaves_every_flushed_row_readable(tmp_path: Path) -> None:
    path = tmp_path / "killed.rrd"
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    proc = subprocess.run(
        [sys.executable, "-c", _KILL_SCRIPT, str(path)], env=env, timeout=100, check=False
    )
    assert proc.returncode == -9

    # No footer (the sink was never finalized), but every message before the kill is whole.
    assert not verify_recording(path)[0]
    ok, output = verify_recording(path, check_footers=False)
    assert ok, output
    # Flushes after calls 500 and 1000; the 200 rows after the last flush were still buffered.
    rows = read_contents(path).rows
    assert rows[bp.TRAIN_REWARD] == 1000
    assert rows[bp.TRAIN_CAMERA] == 100

    repaired = repair_recording(path)
    ok, output = verify_recording(repaired)
    assert ok, output
    assert read_contents(repaired).rows[bp.TRAIN_REWARD] == 1000


_EXIT_SCRIPT = textwrap.dedent(
    """
    import sys
    from pathlib import Path
    from services.evaluator.recording import RunRecorder
    rec = RunRecorder(Path(sys.argv[1]), "run-exit", flush_every=500, flush_interval=None)
    for step in range(700):
        rec.log_train_frame(step, 0.2 * step, 0.25, None)
    sys.exit(0)  # no close(): the exit hook must flush and finalize
    """
)


@pytest.mark.timeout(120)
def test_a_normal_exit_without_close_keeps_every_row(tmp_path: Path) -> None:
    path = tmp_path / "exited.rrd"
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    proc = subprocess.run(
        [sys.executable, "-c", _EXIT_SCRIPT, str(path)], env=env, timeout=100, check=False
    )
    assert proc.returncode == 0
    ok, output = verify_recording(path)
    assert ok, output
    assert read_contents(path).rows[bp.TRAIN_REWARD] == 700


def test_bad_input_is_refused_with_the_field_named(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="camera_every"):
        RunRecorder(tmp_path / "a.rrd", "r", camera_every=0)
    with pytest.raises(ValueError, match="run_id"):
        RunRecorder(tmp_path / "a.rrd", "")
    with RunRecorder(tmp_path / "b.rrd", "r") as rec:
        with pytest.raises(ValueError, match="image"):
            rec.log_train_frame(0, 0.0, 0.1, np.zeros((5, 100, 3), np.float32))
        with pytest.raises(ValueError, match="action"):
            rec.log_eval_step(EVAL, 0, 0.0, _image(0), (0.0, 0.0, 0.0), 1.0, 9, 0.0)
        with pytest.raises(ValueError, match="action_counts"):
            rec.log_eval_summary(EVAL, [1, 2, 3])
        with pytest.raises(ValueError, match="centre_xy"):
            rec.log_track("bad", np.zeros((3, 3)))
    with pytest.raises(FileExistsError, match=r"b\.rrd"):
        RunRecorder(tmp_path / "b.rrd", "r")
    with pytest.raises(RuntimeError, match="closed"):
        rec.log_learner_stats(0, 0.5, None)


# ------------------------------------------------------------------------- trackshift view


def test_view_print_lists_the_runs_recordings(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    folder = tmp_path / "recordings"
    folder.mkdir()
    for name in ("train.rrd", "eval.rrd", "notes.txt"):
        (folder / name).write_bytes(b"")
    assert view.main([str(tmp_path), "--print"]) == 0
    assert capsys.readouterr().out.split() == [str(folder / "eval.rrd"), str(folder / "train.rrd")]


def test_view_without_recordings_is_a_clear_error(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    assert view.main([str(tmp_path), "--print"]) == 1
    assert "no recordings in" in capsys.readouterr().err
    assert view.main([str(tmp_path / "missing")]) == 1
    assert "no such run directory" in capsys.readouterr().err


@pytest.mark.timeout(60)
def test_view_spawns_the_viewer_on_every_recording(tmp_path: Path) -> None:
    folder = tmp_path / "recordings"
    folder.mkdir()
    files = [folder / "a.rrd", folder / "b.rrd"]
    for path in files:
        path.write_bytes(b"")
    argv_file = tmp_path / "argv.txt"
    fake = tmp_path / "fake-rerun"
    fake.write_text(f'#!/bin/sh\nprintf "%s\\n" "$@" > {argv_file}\nexit 3\n')
    fake.chmod(0o755)
    assert view.main([str(tmp_path), "--rerun", str(fake)]) == 3
    # Loopback unless told otherwise.
    assert argv_file.read_text().split() == ["--bind", "127.0.0.1", *map(str, files)]
    assert view.main([str(tmp_path), "--web", "--bind", "0.0.0.0", "--rerun", str(fake)]) == 3
    assert argv_file.read_text().split() == ["--bind", "0.0.0.0", "--web-viewer", *map(str, files)]
