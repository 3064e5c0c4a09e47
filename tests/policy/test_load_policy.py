"""``trackshift.load_policy``: a run's snapshots as policies acting on the env's frames."""

from __future__ import annotations

from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest

import trackshift
from protocol.codec import decode
from protocol.messages import PolicySnapshot
from services.policy.greedy import GreedyPolicy
from services.policy.observation import Observation
from tests.policy.runs import make_tiny_run, write_dqn_snapshot


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return make_tiny_run(tmp_path_factory.mktemp("tiny") / "run")


def test_the_last_snapshot_by_default_and_any_version_by_number(run_dir: Path) -> None:
    last = trackshift.load_policy(run_dir)
    assert (last.version, last.kind, last.reason) == (1, "qtable", "subtask_end")
    assert last.path == run_dir / "snapshots" / "v00001.snap"
    first = trackshift.load_policy(run_dir, version=0)
    assert (first.version, first.step, first.subtask) == (0, 0, -1)
    alone = trackshift.load_policy(run_dir / "snapshots" / "v00001.snap")
    assert alone.version == 1


def test_a_qtable_acts_as_the_evaluator_does_on_the_simulator_s_deviation(run_dir: Path) -> None:
    # The policy measures d on the frame; the evaluator gets d from the simulator: same actions.
    policy = trackshift.load_policy(run_dir, seed=3, scene="inverted")
    snap = decode(policy.path.read_bytes(), PolicySnapshot)
    reference = GreedyPolicy.from_snapshot(snap.kind, snap.metadata, snap.weights, seed=3)
    env = gym.make("trackshift/LineFollower-v0", track="zero", overrides={"scene": "inverted"})
    obs, info = env.reset(seed=2)
    policy.reset()
    reference.reset(Observation(obs, info["deviation"]))
    ours, theirs = [], []
    for _ in range(60):
        a = policy.act(obs)
        ours.append(a)
        theirs.append(reference.act(Observation(obs, info["deviation"])))
        obs, _, terminated, truncated, info = env.step(a)
        if terminated or truncated:
            break
    assert ours == theirs and all(0 <= a <= 8 for a in ours)
    env.close()


def test_a_deep_policy_restarts_its_frame_stack_on_reset(tmp_path: Path) -> None:
    write_dqn_snapshot(tmp_path / "snapshots" / "v00000.snap", seed=5)
    policy = trackshift.load_policy(tmp_path)
    assert policy.kind == "dqn"
    env = gym.make("trackshift/LineFollower-v0", track="slalom")

    def episode() -> list[int]:
        obs, _ = env.reset(seed=4)
        policy.reset()
        actions = []
        for _ in range(15):
            actions.append(policy.act(obs))
            obs, _, terminated, truncated, _ = env.step(actions[-1])
            if terminated or truncated:
                break
        return actions

    assert episode() == episode()
    env.close()


def test_a_missing_path_is_named(tmp_path: Path) -> None:
    with pytest.raises(trackshift.PolicyLoadError, match="no such run directory") as e:
        trackshift.load_policy(tmp_path / "nope")
    assert e.value.path == tmp_path / "nope" and e.value.versions == ()
    with pytest.raises(trackshift.PolicyLoadError, match=r"no snapshots/v\*\.snap here"):
        trackshift.load_policy(tmp_path)


def test_an_unknown_version_lists_the_versions_there(run_dir: Path) -> None:
    message = "no policy version 7; versions there: 0, 1"
    with pytest.raises(trackshift.PolicyLoadError, match=message):
        trackshift.load_policy(run_dir, version=7)
    with pytest.raises(trackshift.PolicyLoadError, match="holds policy version 1, not 0"):
        trackshift.load_policy(run_dir / "snapshots" / "v00001.snap", version=0)
    with pytest.raises(trackshift.PolicyLoadError, match="version: expected an int"):
        trackshift.load_policy(run_dir, version=-1)


def test_a_damaged_snapshot_is_refused_with_its_path(run_dir: Path, tmp_path: Path) -> None:
    good = (run_dir / "snapshots" / "v00001.snap").read_bytes()
    (tmp_path / "snapshots").mkdir()
    target = tmp_path / "snapshots" / "v00001.snap"
    (tmp_path / "snapshots" / "v00000.snap").write_bytes(
        (run_dir / "snapshots" / "v00000.snap").read_bytes()
    )
    flipped = bytearray(good)
    flipped[-5] ^= 0x01  # a bit of the table's last value
    target.write_bytes(bytes(flipped))
    with pytest.raises(trackshift.PolicyLoadError, match="checksum mismatch") as e:
        trackshift.load_policy(tmp_path)
    assert str(target) in str(e.value) and "versions there: 0, 1" in str(e.value)
    target.write_bytes(b"not a snapshot")
    with pytest.raises(trackshift.PolicyLoadError, match="not a policy snapshot"):
        trackshift.load_policy(tmp_path)
    (tmp_path / "snapshots" / "v00002.snap").write_bytes(good)  # v1 under v2's name
    with pytest.raises(trackshift.PolicyLoadError, match="holds policy version 1, its name says"):
        trackshift.load_policy(tmp_path)


def test_only_a_camera_frame_is_acted_on(run_dir: Path) -> None:
    policy = trackshift.load_policy(run_dir)
    with pytest.raises(ValueError, match="image: expected uint8"):
        policy.act(np.zeros((5, 100, 3), dtype=np.float32))
    with pytest.raises(ValueError, match="unknown scene"):
        trackshift.load_policy(run_dir, scene="moon")
