"""Varied start poses: the lateral offset and heading drawn at each reset, within their bounds,
from the seeded generator only when they are on."""

from __future__ import annotations

import math

import numpy as np
import pytest

from services.common.config_file import MAX_START_HEADING_DEG, MAX_START_OFFSET
from services.simulator.control import Refused, check_open
from services.simulator.sim import Simulation
from services.simulator.tracks import known_tracks
from services.simulator.world import apply_overrides, named_world

VARIED = {"start_offset": MAX_START_OFFSET, "start_heading_deg": MAX_START_HEADING_DEG}


def offset_and_turn(sim: Simulation, pose: tuple[float, float, float]) -> tuple[float, float]:
    """(metres to the left of the start pose, degrees turned from its heading) of a pose."""
    s = sim.track.start
    left = -(pose[0] - s.x) * math.sin(s.theta) + (pose[1] - s.y) * math.cos(s.theta)
    along = (pose[0] - s.x) * math.cos(s.theta) + (pose[1] - s.y) * math.sin(s.theta)
    assert along == pytest.approx(0.0, abs=1e-12)  # moved only sideways
    return left, math.degrees(pose[2] - s.theta)


def test_the_default_world_starts_on_the_start_pose_and_draws_only_the_bias() -> None:
    world = named_world("default")
    assert (world.start_offset, world.start_heading_deg) == (0.0, 0.0)
    sim = Simulation("zero", world, seed=4)
    start = sim.track.start
    assert sim.reset().pose == (start.x, start.y, start.theta)
    reference = np.random.default_rng(4)
    reference.uniform(-world.wheel_bias, world.wheel_bias, size=2)
    reference.standard_normal((5, 100), dtype=np.float32)  # the first frame's camera noise
    assert sim.rng.bit_generator.state == reference.bit_generator.state


def test_the_offsets_are_drawn_after_the_bias_within_their_bounds() -> None:
    world = apply_overrides(named_world("default"), {**VARIED, "camera_noise": 0.0})
    sim = Simulation("slalom", world, seed=7)
    reference = np.random.default_rng(7)
    drawn = []
    for _ in range(30):
        left, turn = offset_and_turn(sim, sim.reset().pose)
        reference.uniform(-world.wheel_bias, world.wheel_bias, size=2)
        want_left = reference.uniform(-MAX_START_OFFSET, MAX_START_OFFSET)
        want_turn = reference.uniform(-MAX_START_HEADING_DEG, MAX_START_HEADING_DEG)
        assert left == pytest.approx(want_left, abs=1e-12)
        assert turn == pytest.approx(want_turn, abs=1e-9)
        assert abs(left) <= MAX_START_OFFSET and abs(turn) <= MAX_START_HEADING_DEG
        drawn.append((left, turn))
    assert len(set(drawn)) == 30
    # Both signs of both draws occur over 30 resets.
    assert min(d[0] for d in drawn) < 0 < max(d[0] for d in drawn)
    assert min(d[1] for d in drawn) < 0 < max(d[1] for d in drawn)


def test_only_the_heading_draws_one_number() -> None:
    world = apply_overrides(named_world("ideal"), {"start_heading_deg": 10.0})
    sim = Simulation("straight", world, seed=2)
    left, turn = offset_and_turn(sim, sim.reset().pose)
    assert left == pytest.approx(0.0, abs=1e-12)
    assert turn == pytest.approx(np.random.default_rng(2).uniform(-10.0, 10.0), abs=1e-9)


def test_the_same_seed_gives_the_same_poses() -> None:
    world = apply_overrides(named_world("default"), VARIED)

    def poses(seed: int) -> list[tuple[float, float, float]]:
        sim = Simulation("zero", world, seed=seed)
        return [sim.reset().pose for _ in range(10)]

    assert poses(3) == poses(3)
    assert poses(3) != poses(4)


@pytest.mark.parametrize("track", known_tracks())
def test_the_line_is_in_view_from_every_extreme_start(track: str) -> None:
    sim = Simulation(track, "ideal", seed=0)
    start = sim.track.start
    for side in (-1, 1):
        for turn in (-1, 1):
            off = side * MAX_START_OFFSET
            theta = start.theta + turn * math.radians(MAX_START_HEADING_DEG)
            x, y = start.x - off * math.sin(start.theta), start.y + off * math.cos(start.theta)
            result = sim.place(x, y, theta)
            assert result.deviation is not None and not result.terminated, (track, side, turn)


def test_a_moved_start_still_starts_at_no_progress() -> None:
    world = apply_overrides(named_world("ideal"), VARIED)
    sim = Simulation("zero", world, seed=5)
    for _ in range(10):
        # The camera moves at most 4 cm x (1 - cos 30 deg) along the track: about 5 mm.
        assert abs(sim.reset().progress) < 0.006


@pytest.mark.parametrize(
    "bad",
    [
        {"start_offset": -0.001},
        {"start_offset": MAX_START_OFFSET * 1.01},
        {"start_offset": "1cm"},
        {"start_heading_deg": MAX_START_HEADING_DEG + 1},
        {"start_heading_deg": float("nan")},
        {"start_heading_deg": True},
    ],
)
def test_out_of_bounds_start_poses_are_refused_naming_the_field(bad: dict[str, object]) -> None:
    key = next(iter(bad))
    with pytest.raises(ValueError, match=key):
        apply_overrides(named_world("default"), bad)


def test_a_request_is_bounded_too() -> None:
    with pytest.raises(Refused, match="at most 30"):
        check_open("eval-0", "zero", {"start_heading_deg": 90.0}, base=named_world("default"),
                   tracks={"zero"}, open_envs=[])  # fmt: skip
    worlds, _ = check_open("eval-0", "zero", VARIED, base=named_world("default"),
                           tracks={"zero"}, open_envs=[])  # fmt: skip
    world = worlds[0]
    assert (world.start_offset, world.start_heading_deg) == (0.01, 30.0)
