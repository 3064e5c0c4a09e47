"""Camera, deviation on the image, reward: against geometry and the paper's formula."""

from __future__ import annotations

import numpy as np
import pytest

from services.simulator.camera import PIXEL_SIZE, WIDTH, colour, detect_left_edge, sample_coverage
from services.simulator.floor import floor_for
from services.simulator.reward import reward
from services.simulator.scenes import SCENES
from services.simulator.sim import Simulation
from services.simulator.tracks import load_track

HALF_WIDTH = 0.0125

# Robot y on the straight (line centre at y = 0, heading +x): the camera centre is left of the
# line centre by y, so the line's left edge is (HALF_WIDTH - y) left of the optical axis.
OFFSETS = [0.0125, 0.0, 0.02, -0.02, 0.035, 0.05, 0.0101, -0.035]


def geometric_d(y: float) -> float:
    return WIDTH / 2 - (HALF_WIDTH - y) / PIXEL_SIZE


def spec_reward(d: float) -> float:
    return 0.5 - abs((d - 50.0) / 50.0)


@pytest.mark.parametrize("world", ["ideal", "default"])
@pytest.mark.parametrize("y", OFFSETS)
def test_deviation_matches_geometry_within_one_pixel(world: str, y: float) -> None:
    sim = Simulation("straight", world, seed=7)
    result = sim.place(1.0, y, 0.0)
    assert result.deviation is not None
    assert abs(result.deviation - geometric_d(y)) < 1.0
    assert result.reward == pytest.approx(spec_reward(result.deviation))
    assert result.normalised_deviation == pytest.approx((result.deviation - 50) / 50)
    if world == "ideal":  # without camera noise the sub-pixel estimate is much better than 1 px
        assert abs(result.deviation - geometric_d(y)) < 0.05


def test_start_pose_gives_centre_and_max_reward() -> None:
    result = Simulation("straight", "ideal").reset()
    assert result.deviation == pytest.approx(50.0, abs=0.05)
    assert result.reward == 0.0  # a reset frame answers no action
    assert spec_reward(result.deviation) == pytest.approx(0.5, abs=1e-3)


def test_columns_run_left_to_right_as_the_robot_sees_them() -> None:
    floor = floor_for(load_track("straight"))
    # Heading +x with the line to the robot's right (robot at y = +0.03): line in the right half.
    cov = sample_coverage(floor, 1.0, 0.03, 0.0)
    assert cov[:, 60:].mean() > cov[:, :40].mean()
    # Heading -x at the same place: left and right swap.
    cov = sample_coverage(floor, 1.2, 0.03, np.pi)
    assert cov[:, :40].mean() > cov[:, 60:].mean()


def test_line_width_in_pixels() -> None:
    floor = floor_for(load_track("straight"))
    cov = sample_coverage(floor, 1.0, 0.0, 0.0).astype(float) / 255.0
    assert cov.sum(axis=1) == pytest.approx(np.full(5, 0.025 / PIXEL_SIZE), abs=0.3)


def test_no_line_and_line_covering_column_zero_give_no_edge() -> None:
    sim = Simulation("straight", "ideal")
    off = sim.place(1.0, 0.5, 0.0)  # far from the line
    assert off.deviation is None and off.terminated and off.reward == -1.0
    sim = Simulation("straight", "ideal")
    # Robot right of the line so that the line covers column 0 (left edge outside the image).
    covering = sim.place(1.0, -0.060, 0.0)
    assert covering.image[:, 0].mean() < 100
    assert covering.deviation is None and covering.terminated


@pytest.mark.parametrize("y", [0.0125, 0.0, 0.03, -0.025])
def test_same_pose_same_deviation_and_reward_in_every_scene(y: float) -> None:
    floor = floor_for(load_track("straight"))
    cov = sample_coverage(floor, 1.0, y, 0.0)
    ds = [detect_left_edge(colour(cov, s), s) for s in SCENES.values()]
    assert all(d is not None for d in ds)
    assert max(ds) - min(ds) < 0.02  # type: ignore[type-var, operator]
    rewards = [reward(d, 1)[0] for d in ds]
    assert max(rewards) - min(rewards) < 1e-3
    # The simulator reports the same for the same pose whatever the scene (noise off).
    from services.simulator.world import apply_overrides, named_world

    sim_ds = []
    for name in SCENES:
        world = apply_overrides(named_world("ideal"), {"scene": name})
        sim_ds.append(Simulation("straight", world).place(1.0, y, 0.0).deviation)
    assert max(sim_ds) - min(sim_ds) < 0.02  # type: ignore[type-var, operator]


def test_inverted_scene_has_a_light_line() -> None:
    from services.simulator.world import apply_overrides, named_world

    world = apply_overrides(named_world("ideal"), {"scene": "inverted"})
    img = Simulation("straight", world).reset().image
    assert img[:, 55:65].mean() > 200 and img[:, :40].mean() < 40


def test_reward_rules() -> None:
    assert reward(50.0, 2) == (0.5, False)
    assert reward(0.0, 2) == (-0.5, False)
    assert reward(100.0, 5) == (-0.5, False)
    assert reward(75.0, 1) == (0.0, False)
    assert reward(None, 2) == (-1.0, True)
    assert reward(50.0, 0) == (-1.0, False)
    assert reward(None, 0) == (-1.0, True)


def test_camera_noise_sigma() -> None:
    sim = Simulation("straight", "default", seed=3)
    img = sim.place(1.0, 0.3, 0.0).image.astype(float)  # bare floor: only noise varies
    grey = img @ np.array([0.299, 0.587, 0.114])
    assert grey.std() == pytest.approx(8.0, rel=0.15)
