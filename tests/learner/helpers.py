"""Tiny synthetic observations and transitions for the learner tests."""

from __future__ import annotations

import numpy as np

from protocol.messages import Command, Message
from services.learner.config import LearnerConfig
from services.learner.presets import PRESETS, get_preset
from services.learner.replay import Transition
from services.policy.observation import Observation


def random_obs(rng: np.random.Generator, deviation: float | None = None) -> Observation:
    image = rng.integers(0, 256, size=(5, 100, 3), dtype=np.uint8)
    d = float(rng.uniform(0, 100)) if deviation is None else deviation
    return Observation(image=image, deviation=d)


def random_transition(rng: np.random.Generator, reward: float | None = None) -> Transition:
    s = rng.integers(0, 256, size=(3, 5, 100), dtype=np.uint8)
    s2 = rng.integers(0, 256, size=(3, 5, 100), dtype=np.uint8)
    r = float(rng.uniform(-0.5, 0.5)) if reward is None else reward
    return Transition(s, int(rng.integers(0, 9)), r, s2, bool(rng.random() < 0.1))


def drive(agent, rng: np.random.Generator, steps: int, start: int = 0) -> list[int]:
    """Run ``steps`` act/step cycles on random frames; returns the actions taken."""
    actions = []
    for i in range(start, start + steps):
        a = agent.act()
        actions.append(a)
        obs = random_obs(rng)
        terminated = i % 23 == 22
        agent.step(a, float(rng.uniform(-0.5, 0.5)), obs, terminated, False)
        if terminated:
            agent.reset(random_obs(rng))
    return actions


def small_preset(preset: str, **overrides: object) -> LearnerConfig:
    """``preset`` at test scale: a buffer of 64, a target copy every 10 steps, replay batches and
    reference samples of 4, an ER variant's episodic memory of 30; ``overrides`` on top."""
    method = PRESETS[preset].method
    base: dict[str, object] = {"buffer_size": 64, "target_update_period": 10}
    if method in ("er", "er-agem", "er-gem"):
        base["batch_size"] = 4
    if method in ("gem", "agem", "er-agem", "er-gem"):
        base["memory_batch_size"] = 4
    if method in ("er-agem", "er-gem"):
        base["episodic_size"] = 30
    return get_preset(preset, {**base, **overrides})


class Sink:
    """What a learner core emits: the commands kept, in order."""

    def __init__(self) -> None:
        self.sent: list[Command] = []

    def put(self, msg: Message) -> None:
        if isinstance(msg, Command):
            self.sent.append(msg)
