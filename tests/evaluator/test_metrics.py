"""The study's metrics on hand-made frame streams."""

from __future__ import annotations

import numpy as np
import pytest

from protocol.messages import Frame
from services.evaluator.jobs import EvalJob
from services.evaluator.metrics import EpisodeTracker, PhaseStats
from services.evaluator.results import SubtaskResult, build_results

IMG = np.zeros((5, 100, 3), np.uint8)


def frame(seq: int, reward: float = 0.0, *, first=False, term=False, trunc=False, sub=0) -> Frame:
    return Frame(
        env="train", seq=seq, step=seq, subtask=sub, episode=0, episode_step=0, image=IMG,
        reward=reward, terminated=term, truncated=trunc, first=first, subtask_end=False,
        deviation=None if term else 50.0, pose=(0.0, 0.0, 0.0), progress=0.0, sim_time=0.0,
    )  # fmt: skip


def stream() -> list[Frame]:
    # episode 1: rewards 0.5, 0.25, then the line is lost (-1); episode 2: 0.5 then cut.
    return [
        frame(0, first=True),
        frame(1, 0.5),
        frame(2, 0.25),
        frame(3, -1.0, term=True),
        frame(4, first=True),
        frame(5, 0.5, trunc=True),
    ]


def test_phase_stats_match_hand_computation() -> None:
    stats = PhaseStats()
    for f in stream():
        stats.add(f)
    d = stats.as_dict()
    assert d["sum_reward"] == pytest.approx(0.25)
    assert d["steps"] == 4
    assert d["episodes"] == 2
    assert d["mean_episode_return"] == pytest.approx(0.125)
    assert d["reward_per_step"] == pytest.approx(0.0625)
    assert d["line_losses"] == 1


def test_episode_tracker_cuts_episodes() -> None:
    tracker = EpisodeTracker()
    for f in stream():
        tracker.add(f)
    returns = [(e.episode_return, e.length, e.end) for e in tracker.episodes]
    assert returns == [(-0.25, 3, "terminated"), (0.5, 1, "truncated")]


class CountingPolicy:
    def __init__(self) -> None:
        self.resets = 0

    def reset(self, obs: object) -> None:
        self.resets += 1

    def act(self, obs: object) -> int:
        return 2


def test_eval_job_answers_a_resent_frame_again_and_counts_it_once() -> None:
    policy = CountingPolicy()
    job = EvalJob("x", 0, 1, {"track": "straight"}, steps=3, env="eval-0", policy=policy,
                  make_obs=lambda img, d: (img, d))  # fmt: skip
    actions = []
    for f in [frame(0, first=True), frame(0, first=True), frame(1, 0.5), frame(2, 0.5)]:
        actions.append(job.on_frame(f))
    assert actions == [2, 2, 2, 2]  # the re-sent first frame gets the same answer again
    assert not job.done
    assert job.on_frame(frame(3, 0.5)) is None
    assert job.done and job.stats.steps == 3 and job.actions.counts[2] == 3
    assert policy.resets == 1


def test_eval_job_never_acts_on_a_frame_past_the_next() -> None:
    job = EvalJob("x", 0, 1, {"track": "straight"}, steps=3, env="eval-0", policy=CountingPolicy(),
                  make_obs=lambda img, d: (img, d))  # fmt: skip
    assert job.on_frame(frame(0, first=True)) == 2
    assert job.on_frame(frame(40, -1.0, term=True)) is None  # forged: the next is 1
    assert job.ahead == 1 and job.stats.steps == 0
    assert job.on_frame(frame(1, 0.5)) == 2 and job.stats.steps == 1


def test_results_overall_is_the_sum_of_subtasks() -> None:
    subs = []
    for i, r in enumerate((1.0, -2.0, 0.5)):
        h, lp = PhaseStats(r * 10, 100, 4), PhaseStats(r, 10, 1)
        subs.append(SubtaskResult(i, "t", 100, history=h, last_policy=lp, eval_steps=10))
    res = build_results("run", "qtable", 1, subs)
    assert res["schema"] == "trackshift.results/3"
    assert res["overall"]["history"]["sum_reward"] == pytest.approx(-5.0)
    assert res["overall"]["last_policy"]["sum_reward"] == pytest.approx(-0.5)
    assert res["overall"]["history"]["reward_per_step"] == pytest.approx(-5.0 / 300)


def test_results_refuse_a_missing_evaluation() -> None:
    with pytest.raises(ValueError, match="sub-task 0"):
        build_results("run", "qtable", 1, [SubtaskResult(0, "t", 100)])
