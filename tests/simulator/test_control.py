"""Hand controllers using only the 9 actions hold every track, scene and the crossed wheels.

docs/WORLD.md, "World fidelity": simple hand controllers hold every track in the default world; with
the scene's polarity they hold every scene. If these fail, the world has become harder (or broken),
not the learner.
"""

from __future__ import annotations

import pytest

from services.simulator.scenes import SCENES
from services.simulator.sim import Simulation
from services.simulator.world import apply_overrides, named_world
from tests.simulator.helpers import drive, mirrored, proportional

STEPS = 2000


@pytest.mark.parametrize("track", ["straight", "zero", "slalom"])
def test_proportional_controller_holds_each_track(track: str) -> None:
    sim = Simulation(track, "default", seed=21)
    lost, _, results = drive(sim, proportional, STEPS)
    assert lost == 0
    mean = sum(r.reward for r in results) / len(results)
    assert mean > 0.3  # the line stays near the image centre, not just in view
    assert results[-1].progress > 15.0  # and the robot really goes along the track


@pytest.mark.parametrize("scene", list(SCENES))
def test_proportional_controller_holds_every_scene(scene: str) -> None:
    world = apply_overrides(named_world("default"), {"scene": scene})
    lost, _, _ = drive(Simulation("straight", world, seed=22), proportional, STEPS)
    assert lost == 0


def test_mirrored_controller_holds_crossed_wheels() -> None:
    world = apply_overrides(named_world("default"), {"crossed_wheels": True})
    lost, _, _ = drive(Simulation("straight", world, seed=23), mirrored, STEPS)
    assert lost == 0
    # The unmirrored controller steers the wrong way and loses the line.
    lost, _, _ = drive(Simulation("straight", world, seed=23), proportional, 300)
    assert lost > 0


def test_proportional_controller_holds_a_weak_right_motor() -> None:
    world = apply_overrides(named_world("default"), {"motor_gains": [1.0, 0.5]})
    lost, _, _ = drive(Simulation("straight", world, seed=24), proportional, STEPS)
    assert lost == 0
