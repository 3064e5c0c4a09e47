"""The gymnasium env: API checks, registration, render."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import services.simulator
from services.simulator.controllers import ProportionalDerivative
from services.simulator.env import LineFollowerEnv


@pytest.mark.parametrize("track", ["straight", "zero", "slalom"])
def test_check_env(track: str) -> None:
    env = gym.make(services.simulator.ENV_ID, track=track, render_mode="rgb_array")
    check_env(env.unwrapped)


def test_registered_and_made_by_id() -> None:
    services.simulator.register_envs()  # idempotent
    env = gym.make(services.simulator.ENV_ID, track="zero", overrides={"scene": "inverted"})
    obs, info = env.reset(seed=1)
    assert obs.shape == (5, 100, 3) and obs.dtype == np.uint8
    assert {"deviation", "normalised_deviation", "pose", "progress"} <= set(info)
    obs, reward, terminated, truncated, info = env.step(np.int64(2))
    assert isinstance(reward, float) and not terminated and not truncated
    env.close()


def test_spaces_and_render() -> None:
    env = LineFollowerEnv(render_mode="rgb_array")
    assert env.observation_space.shape == (5, 100, 3)
    assert env.action_space.n == 9
    env.reset(seed=0)
    for _ in range(10):
        env.step(1)
    frame = env.render()
    assert frame is not None and frame.shape == (400, 400, 3) and frame.dtype == np.uint8
    assert LineFollowerEnv().render() is None


def test_env_seed_reproduces_and_bad_input() -> None:
    env = LineFollowerEnv(track="slalom")
    a = [env.reset(seed=5)[0]] + [env.step(2)[0] for _ in range(10)]
    b = [env.reset(seed=5)[0]] + [env.step(2)[0] for _ in range(10)]
    assert all(np.array_equal(x, y) for x, y in zip(a, b, strict=True))
    with pytest.raises(ValueError, match=r"0\.\.8"):
        env.step(9)
    with pytest.raises(ValueError, match="known tracks"):
        LineFollowerEnv(track="moon")
    with pytest.raises(ValueError, match="known:"):
        LineFollowerEnv(overrides={"gravity": 9.8})
    with pytest.raises(ValueError, match="render_mode"):
        LineFollowerEnv(render_mode="human")


@pytest.mark.timeout(60)
def test_import_stays_light() -> None:
    import subprocess
    import sys

    code = "import sys, services.simulator; print('torch' in sys.modules, 'zenoh' in sys.modules)"
    out = subprocess.run(
        [sys.executable, "-c", code],
        capture_output=True,
        text=True,
        check=True,
        cwd=str(__import__("pathlib").Path(__file__).resolve().parents[2]),
    )
    assert out.stdout.split() == ["False", "False"]


def test_each_track_has_its_step_limit() -> None:
    limits = {name: LineFollowerEnv(track=name).step_limit for name in ("zero", "straight")}
    # three track lengths at 0.1 m/s and 5 Hz: 3 x 12.28 m / 0.02 m, 3 x 40 m / 0.02 m
    assert limits == {"zero": 1843, "straight": 6000}
    assert LineFollowerEnv(track="zero", step_limit=0).step_limit == 0
    for bad in (-1, 2.5, True):
        with pytest.raises(ValueError, match="step_limit"):
            LineFollowerEnv(step_limit=bad)  # type: ignore[arg-type]


def test_a_good_driver_on_the_closed_track_is_truncated_at_the_limit() -> None:
    env = gym.make(services.simulator.ENV_ID, track="zero")
    _, info = env.reset(seed=1)
    driver = ProportionalDerivative()
    driver.reset()
    steps = 0
    while True:
        _, _, terminated, truncated, info = env.step(driver(info["normalised_deviation"]))
        steps += 1
        if terminated or truncated:
            break
    assert (steps, terminated, truncated) == (1843, False, True)
    assert info["laps"] > 1.0  # it drove laps: the limit, not the line, ended the episode
    with pytest.raises(RuntimeError, match="reset"):
        env.step(1)
    env.reset()
    assert not env.step(1)[3]


def test_a_given_limit_and_no_limit() -> None:
    env = LineFollowerEnv(track="zero", step_limit=3)
    env.reset(seed=0)
    assert [env.step(1)[3] for _ in range(3)] == [False, False, True]
    free = LineFollowerEnv(track="zero", step_limit=0)
    free.reset(seed=0)
    for _ in range(2000):  # past the zero track's 1,843: the robot idles on the line
        _, _, terminated, truncated, _ = free.step(0)
        assert not (terminated or truncated)


@pytest.mark.timeout(60)
@pytest.mark.parametrize(
    "code",
    [
        "import trackshift, gymnasium; gymnasium.make('trackshift/LineFollower-v0').reset(seed=0)",
        "import gymnasium; gymnasium.make('trackshift:trackshift/LineFollower-v0').reset(seed=0)",
        "import sys, trackshift; print('torch' in sys.modules, 'zenoh' in sys.modules)",
    ],
)
def test_registered_by_importing_trackshift_in_a_fresh_process(code: str) -> None:
    import subprocess
    import sys
    from pathlib import Path

    out = subprocess.run(
        [sys.executable, "-c", code],
        capture_output=True,
        text=True,
        timeout=50,
        cwd=str(Path(__file__).resolve().parents[2]),
    )
    assert out.returncode == 0, out.stderr
    if "print" in code:
        assert out.stdout.split() == ["False", "False"]
