"""Hand controllers used by the simulator tests (they use only the 9 actions)."""

from __future__ import annotations

from services.simulator.controllers import MIRROR, proportional_action
from services.simulator.sim import Simulation, StepResult


def proportional(d: float | None) -> int:
    """The slow proportional controller on d (``services.simulator.controllers``)."""
    assert d is not None
    return proportional_action((d - 50.0) / 50.0)


def mirrored(d: float | None) -> int:
    """The proportional controller for crossed wheels: every action mirrored."""
    return MIRROR[proportional(d)]


def drive(sim: Simulation, controller, steps: int) -> tuple[int, int, list[StepResult]]:  # type: ignore[no-untyped-def]
    """Run a controller; return (lines lost, truncations, results)."""
    result = sim.reset()
    lost = truncated = 0
    results = []
    for _ in range(steps):
        result = sim.step(controller(result.deviation))
        results.append(result)
        if result.terminated or result.truncated:
            lost += result.terminated
            truncated += result.truncated
            result = sim.reset()
    return lost, truncated, results
