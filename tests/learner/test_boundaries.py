"""``[learner] boundaries``: what drives the agent's sub-task hooks. The learner's core is fed
a scripted frame stream directly (no Zenoh), with a spy on its agent's hooks.

- announced: the hooks at the frames' sub-task changes and ends, as before;
- detected: at the detector's detections only, the task index counting them, whatever the
  frames' sub-task fields say; the detections are checkpointed and resume bit for bit;
- none: task 0's start, then nothing;
- every mode takes the "subtask_end" snapshots at the true sub-task ends.
"""

from __future__ import annotations

import logging
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from protocol.codec import decode, encode
from protocol.keys import Keys
from protocol.messages import Frame, LearnerStats
from services.common.peers import NoPeers
from services.learner.config import LearnerConfig
from services.learner.core import LearnerCore
from services.learner.detectors import Detector, StepSignal, make_detector
from services.learner.presets import get_preset
from services.learner.settings import LearnerSettings
from tests.streams import frame_stream

from .helpers import Sink

SMALL: dict[str, dict[str, Any]] = {
    "qtable": {},
    "dqn-agem": {"buffer_size": 16, "memory_batch_size": 4, "target_update_period": 10},
    "dqn-ewc": {"buffer_size": 16, "batch_size": 4, "ewc_samples": 4, "target_update_period": 10},
}
PH_FAST = {"detector": "page-hinkley", "ph_block": 2, "ph_warmup": 6, "ph_threshold": 2.0}
"""A Page-Hinkley that can fire within the short scripted streams."""


def config(preset: str, **changes: Any) -> LearnerConfig:
    return get_preset(preset, {**SMALL[preset], **changes})


def make_core(
    cfg: LearnerConfig, seed: int = 3, run_dir: Path | None = None, every: int = 10**9
) -> LearnerCore:
    return LearnerCore(
        Keys("boundaries"), LearnerSettings("test", cfg, seed), run_dir,
        logging.getLogger("test.boundaries"), Sink().put, NoPeers(), checkpoint_every=every,
    )  # fmt: skip


def feed(core: LearnerCore, frames: list[Frame]) -> dict[int, int]:
    sink = Sink()
    core.emit = sink.put
    for f in frames:
        core.on_frame(0, f)
    return {c.frame_seq: c.action for c in sink.sent}


class Spy:
    """Records the agent's hook calls as (hook, index, core step, epsilon after the call)."""

    def __init__(self, core: LearnerCore) -> None:
        self.calls: list[tuple[str, int, int, float]] = []
        agent = core.agent
        start, end = agent.on_subtask_start, agent.on_subtask_end

        def on_start(index: int) -> None:
            start(index)
            self.calls.append(("start", index, core.step, float(agent.epsilon)))

        def on_end(index: int) -> None:
            end(index)
            self.calls.append(("end", index, core.step, float(agent.epsilon)))

        agent.on_subtask_start = on_start  # type: ignore[method-assign]
        agent.on_subtask_end = on_end  # type: ignore[method-assign]

    def hooks(self) -> list[tuple[str, int, int]]:
        return [(h, i, s) for h, i, s, _ in self.calls]


class Scripted(Detector):
    """Fires at the given (1-based) updates; records what it was fed."""

    name = "scripted"

    def __init__(self, at: set[int]) -> None:
        super().__init__()
        self.at = at
        self.fed: list[StepSignal] = []

    def update(self, signal: StepSignal) -> bool:
        super().update(signal)
        self.fed.append(signal)
        return self.steps in self.at


def true_ends(frames: list[Frame]) -> list[int]:
    """The learner's step at each sub-task's end (steps = step frames so far)."""
    ends, step = [], 0
    for f in frames:
        if not f.first:
            step += 1
        if f.subtask_end:
            ends.append(step)
    return ends


def stepped(frames: list[Frame], period: int = 15) -> list[Frame]:
    """``frames`` with rewards near 0.4 and -0.9 by turns every ``period`` frames: a stream
    with many shifts of the reward."""
    out = []
    for f in frames:
        high = (f.seq // period) % 2 == 0
        reward = 0.0 if f.first else (0.4 if high else -0.9) + 0.1 * (f.reward + 0.25)
        out.append(Frame(**{**f.__dict__, "reward": reward}))
    return out


def subtask_end_snapshots(core: LearnerCore) -> list[tuple[int, int]]:
    return [(a.step, a.subtask) for a in core.announcements.values() if a.reason == "subtask_end"]


@pytest.mark.parametrize("preset", sorted(SMALL))
def test_announced_runs_the_hooks_at_the_frames_sub_tasks(preset):
    frames = frame_stream(1, (20, 20, 20))
    core = make_core(config(preset))
    assert core.detector is None
    spy = Spy(core)
    feed(core, frames)
    ends = true_ends(frames)
    assert spy.hooks() == [
        ("start", 0, 0), ("end", 0, ends[0]), ("start", 1, ends[0]),
        ("end", 1, ends[1]), ("start", 2, ends[1]), ("end", 2, ends[2]),
    ]  # fmt: skip
    assert core.detections == [] and core.task == 2


@pytest.mark.parametrize("preset", sorted(SMALL))
def test_announced_is_the_default_and_unchanged(preset):
    """An explicit "announced" is the default config, and acts and learns as it."""
    frames = frame_stream(2, (25, 25))
    default, explicit = config(preset), config(preset, boundaries="announced")
    assert default == explicit
    a, b = make_core(default), make_core(explicit)
    assert feed(a, frames) == feed(b, frames)
    assert a.last_loss == b.last_loss and a.agent.epsilon == b.agent.epsilon


@pytest.mark.parametrize("act_first", [False, True])
@pytest.mark.parametrize("preset", sorted(SMALL))
def test_detected_runs_the_hooks_at_the_detections_only(preset, act_first):
    frames = frame_stream(3, (20, 20, 20))
    core = make_core(config(preset, boundaries="detected", act_first=act_first))
    assert core.detector is not None
    scripted = Scripted({7, 31, 33})
    core.detector = scripted
    spy = Spy(core)
    feed(core, frames)
    assert core.detections == [7, 31, 33] and core.task == 3
    assert spy.hooks() == [
        ("start", 0, 0),
        ("end", 0, 7), ("start", 1, 7),
        ("end", 1, 31), ("start", 2, 31),
        ("end", 2, 33), ("start", 3, 33),
    ]  # fmt: skip
    # epsilon is reset to 1/(t + 1) at each detection (inverse-task), not at the true onsets
    starts = [(i, eps) for h, i, _, eps in spy.calls if h == "start"]
    assert starts == [(i, 1.0 / (i + 1)) for i in range(4)]
    # the detector read the learner's own stream: one signal per learned step, the frames'
    # rewards and image lumas
    step_frames = [f for f in frames if not f.first]
    assert len(scripted.fed) == len(step_frames) == core.step
    assert [s.reward for s in scripted.fed] == [f.reward for f in step_frames]
    gray = [f.image.astype(np.uint16) for f in step_frames]
    lumas = [float((((g[..., 0] * 77 + g[..., 1] * 150 + g[..., 2] * 29 + 128) >> 8)).mean())
             for g in gray]  # fmt: skip
    assert [s.luma for s in scripted.fed] == pytest.approx(lumas)
    assert all(s.loss is not None and np.isfinite(s.loss) for s in scripted.fed)
    # the snapshots the evaluator scores stay at the true ends
    assert subtask_end_snapshots(core) == [(e, i) for i, e in enumerate(true_ends(frames))]
    if preset == "dqn-agem":  # a partition per detected task, none per true one
        assert sorted(core.agent.strategy.episodic.memory.partitions) == [0, 1, 2, 3]


def test_none_runs_task_0s_start_and_nothing_else():
    frames = frame_stream(4, (20, 20, 20))
    core = make_core(config("dqn-agem", boundaries="none"))
    assert core.detector is None
    spy = Spy(core)
    feed(core, frames)
    assert spy.hooks() == [("start", 0, 0)]
    assert core.task == 0 and core.detections == []
    assert sorted(core.agent.strategy.episodic.memory.partitions) == [0]
    assert subtask_end_snapshots(core) == [(e, i) for i, e in enumerate(true_ends(frames))]


def test_a_real_detector_in_the_core_decides_as_it_does_alone():
    """Page-Hinkley on the scripted stream's rewards, with a fall to -1 half way: the core's
    detections are those of the same detector fed the same rewards."""
    frames = frame_stream(5, (60, 60))
    shifted = []
    for f in frames:
        late = f.subtask == 1 and not f.first
        shifted.append(Frame(**{**f.__dict__, "reward": -1.0 if late else f.reward}))
    core = make_core(config("qtable", boundaries="detected", **PH_FAST))
    feed(core, shifted)
    alone = make_detector("page-hinkley", core.settings.config.detector_settings)
    rewards = [f.reward for f in shifted if not f.first]
    expected = [i + 1 for i, r in enumerate(rewards) if alone.update(StepSignal(r, None, 0.0))]
    assert expected and core.detections == expected
    assert core.task == len(expected)


@pytest.mark.parametrize("preset", ["qtable", "dqn-agem"])
def test_a_resumed_detecting_learner_continues_bit_for_bit(tmp_path, preset):
    frames = stepped(frame_stream(6, (40, 40)))
    cfg = config(preset, boundaries="detected", **PH_FAST)
    clean = make_core(cfg, seed=5)
    expected = feed(clean, frames)
    assert len(clean.detections) >= 2
    crashed = make_core(cfg, seed=5, run_dir=tmp_path, every=7)
    feed(crashed, frames[:55])
    resumed = make_core(cfg, seed=99, run_dir=tmp_path, every=7)
    assert resumed.start()
    assert 0 < resumed.step < crashed.step
    assert resumed.detections == [d for d in clean.detections if d <= resumed.step]
    start = resumed.last_seq + 1
    assert feed(resumed, frames[start:]) == {s: a for s, a in expected.items() if s >= start}
    assert resumed.detections == clean.detections and resumed.task == clean.task
    assert resumed.detector is not None and clean.detector is not None
    assert resumed.detector.state_dict() == clean.detector.state_dict()


def test_a_checkpoint_of_another_boundaries_mode_is_refused(tmp_path):
    from services.common.statefile import StateFileError

    frames = frame_stream(7, (20,))
    first = make_core(config("qtable"), run_dir=tmp_path, every=5)
    feed(first, frames)
    first.close()
    other = make_core(config("qtable", boundaries="detected"), run_dir=tmp_path, every=5)
    with pytest.raises(StateFileError, match="boundaries"):
        other.start()


def test_detections_are_in_the_stats_and_the_stats_file(tmp_path):
    frames = stepped(frame_stream(8, (40, 40)))
    core = make_core(config("qtable", boundaries="detected", **PH_FAST), run_dir=tmp_path)
    feed(core, frames)
    assert core.detections
    stats = core.stats(1.0)
    assert stats.detections == core.detections
    assert decode(encode(stats), LearnerStats) == stats
    core.close()
    import json

    written = json.loads((tmp_path / "stats" / "learner.json").read_text())
    assert written["boundaries"] == {
        "mode": "detected", "detector": "page-hinkley", "task": len(core.detections),
        "detected_steps": core.detections, "rejected_signals": 0,
    }  # fmt: skip
    announced = make_core(config("qtable"))
    feed(announced, frames)
    assert announced.stats(1.0).detections == []


def test_a_checkpoint_with_a_malformed_detector_state_is_refused(tmp_path):
    from services.common import statefile
    from services.common.statefile import StateFileError

    cfg = config("qtable", boundaries="detected", **PH_FAST)
    first = make_core(cfg, run_dir=tmp_path, every=5)
    feed(first, stepped(frame_stream(9, (20,))))
    first.close()
    path = tmp_path / statefile.LEARNER_FILE
    good = statefile.load(path, "learner")
    for where, value in (("detector", {"steps": "x"}), ("detector", None), ("task", 1.5)):
        tree = statefile.load(path, "learner")
        tree["driver"]["boundaries"][where] = value
        statefile.save(path, "learner", tree)
        with pytest.raises(StateFileError, match="not a learner checkpoint"):
            make_core(cfg, run_dir=tmp_path, every=5).start()
    statefile.save(path, "learner", good)
    assert make_core(cfg, run_dir=tmp_path, every=5).start()
