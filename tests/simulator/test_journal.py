"""The simulator's recovery files: checkpoints plus the action log regenerate published frames."""

from __future__ import annotations

import numpy as np
import pytest

from protocol.messages import Frame
from services.simulator.checkpoint import dump_runner
from services.simulator.journal import (
    ACTION_LOG,
    ActionLog,
    checkpoint_name,
    latest_checkpoint,
    regenerate,
)
from services.simulator.runner import EnvRunner, Phase
from services.simulator.world import named_world


def frames_equal(a: Frame, b: Frame) -> bool:
    return (
        a.seq == b.seq
        and a.reward == b.reward
        and a.pose == b.pose
        and np.array_equal(a.image, b.image)
        and (a.first, a.terminated, a.truncated, a.subtask) == (b.first, b.terminated,
                                                                b.truncated, b.subtask)
    )  # fmt: skip


def test_regenerate_gives_back_exactly_the_published_frames(tmp_path) -> None:
    world = named_world("default")
    runner = EnvRunner("train", [Phase("straight", world, 150), Phase("zero", world, 150)], 3,
                       announce=True)  # fmt: skip
    published = list(runner.start())
    log = ActionLog(tmp_path / ACTION_LOG)
    rng = np.random.default_rng(1)
    for step in range(300):
        if step % 100 == 0:
            seq = runner.pending.seq
            (tmp_path / checkpoint_name(runner.step_count, seq)).write_bytes(dump_runner(runner))
        log.append(runner.pending.seq, int(rng.integers(1, 9)))
        published += runner.apply(int(ActionLog.read(tmp_path / ACTION_LOG)[-1][1]))
        if runner.done:
            break
    log.close()
    live_seq = runner.seq
    frames = {m.seq: m for m in published if isinstance(m, Frame)}
    for from_seq in (0, 57, 140, 260):
        again = [m for m in regenerate(tmp_path, from_seq, live_seq) if isinstance(m, Frame)]
        wanted = [frames[s] for s in sorted(frames) if s >= from_seq]
        got = {m.seq: m for m in again}
        assert all(frames_equal(got[f.seq], f) for f in wanted)
    latest = latest_checkpoint(tmp_path)
    assert latest is not None and latest.stem.split("-")[2] == f"{200:09d}"


def test_regenerate_refuses_a_frame_older_than_every_checkpoint(tmp_path) -> None:
    runner = EnvRunner("train", [Phase("straight", named_world("default"), 50)], 1)
    runner.start()
    for _ in range(10):
        runner.apply(2)
    (tmp_path / checkpoint_name(runner.step_count, runner.pending.seq)).write_bytes(
        dump_runner(runner)
    )
    with pytest.raises(ValueError, match="reaches back"):
        regenerate(tmp_path, 0, runner.seq)


def test_regenerate_refuses_a_log_that_ends_before_the_live_frame(tmp_path) -> None:
    runner = EnvRunner("train", [Phase("straight", named_world("default"), 50)], 1)
    runner.start()
    (tmp_path / checkpoint_name(0, runner.pending.seq)).write_bytes(dump_runner(runner))
    log = ActionLog(tmp_path / ACTION_LOG)
    for step in range(10):
        if step < 5:  # the rest of the log lost
            log.append(runner.pending.seq, 2)
        runner.apply(2)
    log.close()
    with pytest.raises(ValueError, match=r"ends at frame 5, before frame 10 \(lost or trunc"):
        regenerate(tmp_path, 0, runner.seq)
    assert len([m for m in regenerate(tmp_path, 0, 5) if isinstance(m, Frame)]) == 6
