"""Speedy Q-learning with a constant step of 1/2 is Watkins' update; the preset must differ."""

from __future__ import annotations

import numpy as np

from services.learner.agents import make_agent
from services.learner.presets import get_preset
from services.policy.observation import Observation

IMG = np.zeros((5, 100, 3), np.uint8)


def run(config, seed: int = 3, steps: int = 400) -> np.ndarray:
    agent = make_agent(config, seed)
    rng = np.random.default_rng(0)
    agent.on_subtask_start(0)
    agent.reset(Observation(IMG, 50.0))
    for _ in range(steps):
        a = agent.act()
        d = float(rng.uniform(0, 100))
        agent.step(a, 0.5 - abs(d - 50) / 50, Observation(IMG, d), False, False)
    return np.asarray(agent.state_dict()["q"], dtype=np.float64)


def test_speedy_at_one_half_equals_watkins_at_one_half() -> None:
    watkins = run(get_preset("qtable", {"lr": 0.5}))
    speedy = run(get_preset("qtable", {"lr": 0.5, "qtable_update": "speedy"}))
    np.testing.assert_allclose(speedy, watkins, rtol=0, atol=1e-12)


def test_the_speedy_preset_learns_something_else_than_the_watkins_preset() -> None:
    assert np.abs(run(get_preset("qtable-speedy")) - run(get_preset("qtable"))).max() > 1e-3
