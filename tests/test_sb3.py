"""trackshift.sb3: Stable-Baselines3 with trackshift's frame stack and network (skipped without
stable-baselines3, which only the bench extra installs)."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

import trackshift
from services.policy.network import N_PARAMETERS
from services.policy.observation import FrameStack, Observation
from tests.readme import python_blocks

pytest.importorskip("stable_baselines3")

from trackshift.sb3 import GrayStack  # after the skip: it needs stable-baselines3


def test_the_frame_stack_is_the_learners() -> None:
    # The same seed and actions in a bare env and a wrapped one give the same frames.
    bare = gym.make(trackshift.ENV_ID, track="slalom")
    wrapped = GrayStack(gym.make(trackshift.ENV_ID, track="slalom"))
    reference = FrameStack(3)
    for _ in range(2):  # a second reset refills the stack
        frame, _ = bare.reset(seed=2)
        obs, _ = wrapped.reset(seed=2)
        reference.reset(Observation(frame, None))
        assert obs.shape == (3, 5, 100) and obs.dtype == np.uint8
        assert np.array_equal(obs, reference.frames)
        for action in (2, 5, 7, 2):
            frame = bare.step(action)[0]
            obs = wrapped.step(action)[0]
            reference.push(Observation(frame, None))
            assert np.array_equal(obs, reference.frames)
        assert not np.array_equal(reference.frames[0], reference.frames[-1])  # it moved


@pytest.mark.timeout(240)
def test_the_readme_sb3_example_learns_with_the_paper_s_network() -> None:
    (example,) = python_blocks("## Use a trained policy")[1:]
    assert "total_timesteps=3000" in example
    scope: dict[str, object] = {}
    exec(example.replace("total_timesteps=3000", "total_timesteps=200"), scope)
    model = scope["model"]
    n = sum(p.numel() for p in model.q_net.parameters())
    assert n == N_PARAMETERS
    assert model.num_timesteps == 200
