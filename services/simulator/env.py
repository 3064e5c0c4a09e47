"""The gymnasium environment ``trackshift/LineFollower-v0`` around :class:`Simulation`."""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from numpy.typing import NDArray

from protocol.actions import ACTIONS, CONTROL_PERIOD, N_ACTIONS
from services.simulator.camera import HEIGHT, WIDTH
from services.simulator.sim import Simulation, StepResult
from services.simulator.tracks import Track, load_track
from services.simulator.view import local_view
from services.simulator.world import WorldConfig, apply_overrides, named_world

TRAIL_LENGTH = 2000
"""Axle positions kept for the rendered trail."""

EPISODE_LENGTHS = 3
"""An episode is cut off (truncated) after the steps it takes to drive the track's length this
many times at the top speed: three laps of a closed track, which never ends an episode itself,
and three times an open track's length, which a robot that keeps moving reaches first."""

TOP_SPEED = max(max(wheels) for wheels in ACTIONS)
"""The fastest wheel speed of any action, m/s (0.1: the action driving straight ahead fastest)."""


def episode_step_limit(track: Track) -> int:
    """Steps after which the env truncates an episode on ``track`` (see :data:`EPISODE_LENGTHS`):
    1,843 on the zero track (12.28 m), 6,000 on the straight (40 m), 6,041 on the slalom.

    :param track: the track
    """
    per_step = TOP_SPEED * CONTROL_PERIOD  # metres a step at the top speed
    return math.ceil(round(EPISODE_LENGTHS * track.length / per_step, 6))


def info_of(result: StepResult) -> dict[str, Any]:
    """The env's ``info`` dict for a step result.

    :param result: a Simulation step result
    """
    return {
        "deviation": result.deviation,
        "normalised_deviation": result.normalised_deviation,
        "pose": result.pose,
        "progress": result.progress,
        "laps": result.laps,
        "sim_time": result.sim_time,
        "episode_step": result.episode_step,
        "wheel_speeds": result.wheel_speeds,
    }


class LineFollowerEnv(gym.Env[NDArray[np.uint8], np.int64]):
    """A line-following 3pi on one track: observation the 5 x 100 x 3 camera, 9 actions.

    ``terminated`` when the line is lost (reward -1), ``truncated`` at the end of an open track or
    after :attr:`step_limit` steps (:func:`episode_step_limit` unless given).
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 5}  # noqa: RUF012 - gymnasium API

    def __init__(
        self,
        track: str | Track = "straight",
        world: str | WorldConfig = "default",
        overrides: Mapping[str, Any] | None = None,
        render_mode: str | None = None,
        step_limit: int | None = None,
    ) -> None:
        """:param track: track name, path to a track file, or a Track
        :param world: ``default``, ``ideal`` or a WorldConfig
        :param overrides: world fields to replace (see ``world.apply_overrides``)
        :param render_mode: None or ``rgb_array`` (a top-down view around the robot)
        :param step_limit: steps after which an episode is truncated; None: the track's
            :func:`episode_step_limit`; 0: none (``gymnasium.make``'s own ``max_episode_steps``
            argument adds gymnasium's TimeLimit on top)
        """
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode must be None or 'rgb_array', got {render_mode!r}")
        if step_limit is not None and (type(step_limit) is not int or step_limit < 0):
            raise ValueError(f"step_limit must be None or an int >= 0, got {step_limit!r}")
        self.render_mode = render_mode
        self.track = load_track(track) if isinstance(track, str) else track
        self.step_limit = episode_step_limit(self.track) if step_limit is None else step_limit
        """Steps after which an episode is truncated (0: no limit)."""
        base = named_world(world) if isinstance(world, str) else world
        self.world = apply_overrides(base, overrides)
        self.observation_space = spaces.Box(0, 255, (HEIGHT, WIDTH, 3), dtype=np.uint8)
        self.action_space = spaces.Discrete(N_ACTIONS)
        self._sim: Simulation | None = None
        self._last: StepResult | None = None
        self._trail: list[tuple[float, float]] = []
        self._cut_off = False

    @property
    def simulation(self) -> Simulation:
        """The underlying Simulation (created by the first ``reset``)."""
        if self._sim is None:
            raise RuntimeError("call reset() first")
        return self._sim

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[NDArray[np.uint8], dict[str, Any]]:
        """Start an episode at the track's start pose.

        :param seed: reseeds the simulation (the same seed and actions give the same frames)
        :param options: unused
        """
        super().reset(seed=seed)
        if self._sim is None or seed is not None:
            sim_seed = seed if seed is not None else int(self.np_random.integers(2**63))
            if self._sim is None:
                self._sim = Simulation(self.track, self.world, sim_seed)
            result = self._sim.reset(seed=sim_seed)
        else:
            result = self._sim.reset()
        self._last = result
        self._trail = [result.pose[:2]]
        self._cut_off = False
        return result.image, info_of(result)

    def step(
        self, action: np.int64 | int
    ) -> tuple[NDArray[np.uint8], float, bool, bool, dict[str, Any]]:
        """One 0.2 s control step.

        :param action: 0..8
        :raises ValueError: action outside the action space
        :raises RuntimeError: called before ``reset()`` or after the episode ended
        """
        if self._cut_off:
            raise RuntimeError("call reset() first (the episode reached its step limit)")
        result = self.simulation.step(int(action) if isinstance(action, np.integer) else action)
        truncated = result.truncated
        limit = self.step_limit
        if limit and result.episode_step >= limit and not result.terminated:
            truncated = self._cut_off = True
        self._last = result
        self._trail.append(result.pose[:2])
        if len(self._trail) > TRAIL_LENGTH:
            del self._trail[: len(self._trail) - TRAIL_LENGTH]
        return result.image, result.reward, result.terminated, truncated, info_of(result)

    def render(self) -> NDArray[np.uint8] | None:
        """A 400 x 400 top-down RGB view around the robot (track, robot, camera footprint,
        trail), or None without ``render_mode="rgb_array"``."""
        if self.render_mode != "rgb_array":
            return None
        sim = self.simulation
        pose = self._last.pose if self._last is not None else sim.robot.pose
        return local_view(sim.floor, sim.scene, pose, self._trail)
