"""``trackshift play`` on a finished run: reward per step, the video, the Rerun file, bad input."""

from __future__ import annotations

import re
from pathlib import Path

import cv2
import pytest

from tests.policy.runs import make_tiny_run
from trackshift.cli import main as cli
from trackshift.tools.rrd import read_contents

STEP_LINE = re.compile(r"episode (\d+) step (\d+): action [1-9] reward ([+-]\d+\.\d{4}) ")
EPISODE_LINE = re.compile(r"episode (\d+): (\d+) steps, return (-?\d+\.\d{4}) \((.+)\)")


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return make_tiny_run(tmp_path_factory.mktemp("tiny") / "run")


def test_prints_the_reward_of_every_step_and_each_episode_s_return(
    run_dir: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    assert cli(["play", str(run_dir), "--track", "zero", "--episodes", "2", "--steps", "40"]) == 0
    out = capsys.readouterr().out
    steps = [m.groups() for m in STEP_LINE.finditer(out)]
    episodes = [m.groups() for m in EPISODE_LINE.finditer(out)]
    assert [e[0] for e in episodes] == ["1", "2"]
    for number, count, total, why in episodes:
        rewards = [float(r) for ep, _, r in steps if ep == number]
        assert len(rewards) == int(count) <= 40
        assert [int(s) for ep, s, _ in steps if ep == number] == list(range(1, int(count) + 1))
        assert float(total) == pytest.approx(sum(rewards), abs=5e-4 * len(rewards))
        assert why in ("line lost", "step limit")
    assert "policy v1 (qtable, step 200)" in out


def test_a_video_and_a_recording_of_the_steps(
    run_dir: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    video = tmp_path / "out" / "play.mp4"
    argv = ["play", str(run_dir), "--track", "zero", "--steps", "12", "--version", "0"]
    assert cli([*argv, "--seed", "3", "--video", str(video), "--rerun", "--quiet"]) == 0
    out = capsys.readouterr().out
    (count,) = [int(m.group(2)) for m in EPISODE_LINE.finditer(out)]
    assert "step 1:" not in out  # --quiet
    capture = cv2.VideoCapture(str(video))
    frames = []
    while True:
        ok, frame = capture.read()
        if not ok:
            break
        frames.append(frame.shape)
    capture.release()
    assert len(frames) == count + 1  # the reset's frame, then one a step
    assert frames[0] == (400 + 20 + 24, 400, 3)  # top-down view, camera strip, caption
    contents = read_contents(video.with_suffix(".rrd"))
    assert contents.application_id == "trackshift-play"
    assert {"camera", "topdown/robot"} <= set(contents.rows)
    assert contents.rows["reward"] == contents.rows["action"] == count
    assert {"topdown/track", "policy"} <= contents.static


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--track", "moon"], "known tracks: slalom, straight, zero"),
        (["--track", "zero", "--scene", "sepia"], "known scenes: default, blue_grey"),
        (["--track", "zero", "--version", "9"], "no policy version 9; versions there: 0, 1"),
        (["--track", "zero", "--episodes", "0"], "--episodes: must be >= 1"),
        (["--track", "zero", "--video", "x.avi"], "--video: must name an .mp4 file"),
    ],
)
def test_bad_input_exits_2_naming_it(
    run_dir: Path, args: list[str], message: str, capsys: pytest.CaptureFixture[str]
) -> None:
    assert cli(["play", str(run_dir), *args]) == 2
    assert message in capsys.readouterr().err


def test_a_missing_run_directory_exits_2(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    assert cli(["play", str(tmp_path / "nope"), "--track", "zero"]) == 2
    assert "no such run directory or snapshot file" in capsys.readouterr().err
