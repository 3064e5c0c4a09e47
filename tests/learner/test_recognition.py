"""``[learner] recognise``: a detected task recognised as a return to an earlier one.

The memory folds the new task's partition into the earlier one's; a two-window detector's test
tells whether two references are of one setting; in the core, a stream A B A of image
brightness gives two detections, the second recognised as task 0 once its reference is full,
the epsilon reset untouched; the recognition state resumes bit for bit and a malformed one is
refused.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pytest

from protocol.messages import Frame
from services.common.config_file import ConfigError
from services.learner.config import LearnerConfig
from services.learner.detectors import StepSignal, make_detector
from services.learner.detectors.windows import TwoWindowDetector
from services.learner.presets import get_preset
from services.learner.recognition import Recogniser
from services.learner.replay import PartitionedMemory
from tests.streams import frame_stream

from .helpers import random_transition
from .test_boundaries import SMALL, Spy, feed, make_core

WD_FAST = {"detector": "wasserstein", "wd_window": 10, "wd_thin": 1, "wd_stride": 1}
"""Windows of 10 samples, every step kept: a decision 10 steps after each detection."""
BRIGHT, DARK = 200, 60


def config(preset: str = "dqn-agem", **changes: Any) -> LearnerConfig:
    fields = {"boundaries": "detected", "recognise": True, **WD_FAST, **changes}
    return get_preset(preset, {**SMALL[preset], **fields})


def scenes(levels: tuple[int, ...], steps: int = 60, seed: int = 1) -> list[Frame]:
    """A scripted stream whose sub-task k shows a uniform grey image of about ``levels[k]``."""
    rng = np.random.default_rng(seed)
    out = []
    for f in frame_stream(seed, (steps,) * len(levels)):
        value = levels[f.subtask] + int(rng.integers(-6, 7))
        image = np.full((5, 100, 3), value, dtype=np.uint8)
        out.append(Frame(**{**f.__dict__, "image": image}))
    return out


def test_merge_folds_a_partition_into_an_earlier_one() -> None:
    rng = np.random.default_rng(0)
    memory = PartitionedMemory(30, 3, rng)
    for index in range(3):
        memory.open(index)
        for _ in range(4):
            memory.add(random_transition(rng))
    assert {i: len(p) for i, p in memory.partitions.items()} == {0: 4, 1: 4, 2: 4}
    memory.merge(2, 0)
    assert sorted(memory.partitions) == [0, 1] and memory.current == 0
    assert len(memory.partitions[0]) == 8  # 8 offered to a share of 10: all kept
    assert memory.partitions[0].seen == 8
    assert [len(p) for p in memory.past()] == [4]  # task 1 constrains, task 0 is current
    memory.add(random_transition(rng))
    assert len(memory.partitions[0]) == 9
    with pytest.raises(ValueError, match="merge: partitions 2 into 0"):
        memory.merge(2, 0)
    with pytest.raises(ValueError, match="merge"):
        memory.merge(1, 1)


def _filled(detector: TwoWindowDetector, values: np.ndarray) -> None:
    detector.reference = [float(v) for v in values]


def test_nearest_is_the_earlier_reference_the_test_cannot_tell_apart() -> None:
    detector = make_detector("wasserstein", {"wd_window": 10, "wd_thin": 1, "wd_stride": 1})
    assert isinstance(detector, TwoWindowDetector)
    rng = np.random.default_rng(2)
    a, b = 100 + rng.normal(0, 3, 10), 40 + rng.normal(0, 3, 10)
    with pytest.raises(ValueError, match="not full"):
        detector.nearest({0: list(a)})
    current = 100.5 + rng.normal(0, 3, 10)
    _filled(detector, current)
    assert detector.nearest({0: list(a), 1: list(b)}) == 0
    assert detector.nearest({1: list(b)}) is None
    assert detector.nearest({}) is None
    # two earlier references pass (shifted by a tenth and by two thirds of their spread): the
    # nearer by the test's statistic
    assert detector.nearest({3: list(current + 2.0), 5: list(current + 0.3)}) == 5
    ks = make_detector("ks-image", {"ks_window": 10, "ks_thin": 1, "ks_stride": 1})
    assert isinstance(ks, TwoWindowDetector)
    _filled(ks, b + 0.1)
    assert ks.nearest({0: list(a), 1: list(b)}) == 1


@pytest.mark.parametrize("changes", [{"recognise": False}, {}])
def test_a_return_to_a_scene_is_recognised_and_its_partition_reused(changes) -> None:
    frames = scenes((BRIGHT, DARK, BRIGHT))
    core = make_core(config(**changes))
    spy = Spy(core)
    feed(core, frames)
    assert len(core.detections) == 2 and core.task == 2
    first, second = core.detections
    # detected in the scene's first steps after each shift (60 steps a sub-task)
    assert 60 < first <= 70 and 120 < second <= 130
    memory = core.agent.strategy.episodic.memory
    # the hooks at the detections only; epsilon reset to 1/(t + 1) there, never at recognition
    assert [(h, i) for h, i, _ in spy.hooks()] == [
        ("start", 0), ("end", 0), ("start", 1), ("end", 1), ("start", 2)
    ]  # fmt: skip
    if not changes:  # recognising: task 2 is task 0 again, 10 steps after its detection
        assert core.recogniser is not None
        assert core.recogniser.revisits == [(second + 10, 2, 0)]
        assert sorted(core.recogniser.references) == [0, 1]
        assert sorted(memory.partitions) == [0, 1] and memory.current == 0
        assert core.boundaries_stats()["revisits"] == [[second + 10, 2, 0]]
        assert core.stats(1.0).revisits == [[second + 10, 2, 0]]  # for results.json
    else:
        assert core.recogniser is None
        assert sorted(memory.partitions) == [0, 1, 2] and memory.current == 2
        assert "revisits" not in core.boundaries_stats()
        assert core.stats(1.0).revisits is None


def test_a_new_scene_is_not_taken_for_an_earlier_one() -> None:
    core = make_core(config())
    feed(core, scenes((BRIGHT, DARK, 130)))
    assert len(core.detections) == 2
    assert core.recogniser is not None and core.recogniser.revisits == []
    assert sorted(core.recogniser.references) == [0, 1, 2]
    assert sorted(core.agent.strategy.episodic.memory.partitions) == [0, 1, 2]


def test_a_resumed_recognising_learner_continues_bit_for_bit(tmp_path: Path) -> None:
    frames = scenes((BRIGHT, DARK, BRIGHT), seed=4)
    cfg = config()
    clean = make_core(cfg, seed=5)
    expected = feed(clean, frames)
    assert clean.recogniser is not None and clean.recogniser.revisits
    _, second = clean.detections
    # the last checkpoint between the second detection and its recognition
    crashed = make_core(cfg, seed=5, run_dir=tmp_path, every=second + 3)
    cut = next(i for i, f in enumerate(frames) if f.step == second + 6)
    feed(crashed, frames[:cut])
    assert crashed.recogniser is not None and crashed.recogniser.pending == 2
    resumed = make_core(cfg, seed=99, run_dir=tmp_path, every=second + 3)
    assert resumed.start()
    assert resumed.step == second + 3 and resumed.recogniser is not None
    assert resumed.recogniser.pending == 2 and resumed.recogniser.revisits == []
    start = resumed.last_seq + 1
    assert feed(resumed, frames[start:]) == {s: a for s, a in expected.items() if s >= start}
    assert resumed.recogniser.state_dict() == clean.recogniser.state_dict()
    memory = resumed.agent.strategy.episodic.memory
    assert sorted(memory.partitions) == [0, 1] and memory.current == 0


def test_a_checkpoint_with_a_malformed_recognition_state_is_refused(tmp_path: Path) -> None:
    from services.common import statefile
    from services.common.statefile import StateFileError

    cfg = config("qtable")
    core = make_core(cfg, run_dir=tmp_path, every=30)
    feed(core, scenes((BRIGHT, DARK), steps=40))
    path = tmp_path / statefile.LEARNER_FILE
    state = statefile.load(path, "learner")
    for bad in ({"pending": "two"}, {"references": [[0, [1.0]]]}, {"revisits": [[1, 2]]}):
        broken = {**state}
        recognition = {**state["driver"]["boundaries"]["recognition"], **bad}
        boundaries = {**state["driver"]["boundaries"], "recognition": recognition}
        broken["driver"] = {**state["driver"], "boundaries": boundaries}
        statefile.save(path, "learner", broken)
        with pytest.raises(StateFileError, match="recognition"):
            make_core(cfg, run_dir=tmp_path).start()


@pytest.mark.parametrize(
    ("changes", "says"),
    [
        ({"boundaries": "announced", "detector": "page-hinkley"}, "only with boundaries"),
        ({"detector": "page-hinkley"}, "keeps no reference window"),
        ({"recognise": "yes"}, "recognise"),
    ],
)
def test_recognise_is_refused_where_it_cannot_work(changes, says) -> None:
    fields = {"boundaries": "detected", "recognise": True, **changes}
    with pytest.raises(ConfigError, match=says):
        get_preset("dqn-agem", {**SMALL["dqn-agem"], **fields})


def test_the_recogniser_decides_once_each_reference_is_full() -> None:
    detector = make_detector("wasserstein", {"wd_window": 10, "wd_thin": 1, "wd_stride": 1})
    assert isinstance(detector, TwoWindowDetector)
    recogniser = Recogniser(detector)
    for step in range(1, 11):
        assert recogniser.check(step) is None  # task 0's reference still filling
        detector.update(StepSignal(0.0, None, 100.0 + step % 3))
    assert recogniser.check(10) == (0, None)  # new: its reference kept
    assert recogniser.check(11) is None and recogniser.pending is None
    detector.reference.clear()  # as a detection does
    recogniser.started(1)
    assert recogniser.check(12) is None  # its reference not full yet
    _filled(detector, np.array(recogniser.references[0]) + 0.1)
    assert recogniser.check(13) == (1, 0)
    assert recogniser.revisits == [(13, 1, 0)] and sorted(recogniser.references) == [0]
