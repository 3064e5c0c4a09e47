"""One simulated robot on one track: reset, step, observe.

Each control step (0.2 s): the command chosen ``latency_steps`` steps ago reaches the motors, each
wheel follows it through a first-order lag over the physics substeps, the camera renders the floor
at the new pose, d is measured on that image and the reward follows from d and the CHOSEN action.
All randomness (wheel bias, start pose, wheel noise, camera noise) comes from one seeded ``numpy``
Generator, drawn in a fixed order, so the same seed and actions reproduce every observation bit for
bit.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from protocol.actions import ACTIONS, CONTROL_PERIOD, N_ACTIONS, NO_MOVEMENT
from protocol.deviation import normalised_deviation
from services.common.statefile import expect_floats
from services.simulator.camera import HEIGHT, WIDTH, colour, detect_left_edge, sample_coverage
from services.simulator.floor import floor_for
from services.simulator.reward import reward
from services.simulator.robot import Robot
from services.simulator.scenes import get_scene
from services.simulator.tracks import CAMERA_AHEAD, Track, load_track
from services.simulator.world import WorldConfig, named_world

END_MARGIN = 0.01
"""An open track's episode is truncated when the camera centre comes this close (metres) to the
line's end, before the end leaves the image and would read as a lost line."""

_SEARCH_BACK, _SEARCH_AHEAD = 4, 12
"""Polyline edges (5 mm each) searched behind and ahead of the last one for the camera's progress:
the robot moves at most ~2.5 cm a step."""


@dataclass(frozen=True, slots=True)
class StepResult:
    """What one reset or step produced."""

    image: NDArray[np.uint8]
    """Camera frame, (5, 100, 3) uint8 RGB."""
    reward: float
    """Reward of the step's action (0.0 after a reset)."""
    terminated: bool
    """The line was lost (no left edge in the image): call ``reset()``."""
    truncated: bool
    """The end of an open track was reached (no penalty): call ``reset()``."""
    deviation: float | None
    """d: pixel column of the line's left edge, in [0, 100], or None when not found."""
    normalised_deviation: float | None
    """(d - 50) / 50 in [-1, 1], or None."""
    pose: tuple[float, float, float]
    """(x, y, theta) of the axle centre, metres and radians."""
    progress: float
    """Metres the camera has advanced along the track since the start pose (unwrapped over laps
    on closed tracks)."""
    laps: float
    """``progress / track length``: laps on a closed track, the fraction done on an open one."""
    sim_time: float
    """Simulated seconds since this Simulation was created or last reseeded."""
    episode_step: int
    """Steps since the last reset."""
    wheel_speeds: tuple[float, float]
    """Actual (left, right) wheel speeds at the end of the step, m/s."""


class Simulation:
    """A robot on a track in a world, stepped by discrete actions."""

    def __init__(self, track: Track | str, world: WorldConfig | str = "default", seed: int = 0):
        """:param track: a Track or a track name/path for ``load_track``
        :param world: a WorldConfig or a world name for ``named_world``
        :param seed: seed of the simulation's random generator
        """
        self.track = load_track(track) if isinstance(track, str) else track
        self.world = named_world(world) if isinstance(world, str) else world
        self.scene = get_scene(self.world.scene)
        self.floor = floor_for(self.track)
        self.robot = Robot()
        self.rng = np.random.default_rng(seed)
        self.sim_time = 0.0
        w = self.world
        self._dt = CONTROL_PERIOD / w.substeps
        if w.motor_time_constant > 0:
            a = math.exp(-self._dt / w.motor_time_constant)
            mean = w.motor_time_constant / self._dt * (1.0 - a)  # mean of the lag over a substep
            self._lag_mean = [a**k * mean for k in range(w.substeps)]
            self._lag_end = a**w.substeps
        else:
            self._lag_mean = [0.0] * w.substeps
            self._lag_end = 0.0
        self._needs_reset = True
        self._pose = (0.0, 0.0, 0.0)
        self._pending: deque[int] = deque()
        self._gains = (1.0, 1.0)
        self._wheels = (0.0, 0.0)
        self._seg = 0
        self._t = 0.0
        self._lap = 0
        self._steps = 0
        n_seg = len(self.track.points) - 1
        self._n_seg = n_seg
        self._seg_len = np.diff(self.track.cumulative)
        self._seg_dir = np.diff(self.track.points, axis=0) / self._seg_len[:, None]
        self._s0 = self.track.start_s
        pts = self.track.points
        self._lists = (
            pts[:-1, 0].tolist(),
            pts[:-1, 1].tolist(),
            self._seg_dir[:, 0].tolist(),
            self._seg_dir[:, 1].tolist(),
            self._seg_len.tolist(),
        )

    # -- public API -------------------------------------------------------------------------

    def reset(self, seed: int | None = None) -> StepResult:
        """Put the robot back at the track's start pose, at rest, and draw the episode's wheel bias
        (then its start offset and heading, when the world has them).

        :param seed: if given, reseed the random generator (and restart ``sim_time``) first
        """
        if seed is not None:  # a reseeded simulation starts afresh, clock included
            self.rng = np.random.default_rng(seed)
            self.sim_time = 0.0
        w = self.world
        b = w.wheel_bias
        if b > 0:
            gl, gr = self.rng.uniform(-b, b, size=2)
            self._gains = (1.0 + float(gl), 1.0 + float(gr))
        else:
            self._gains = (1.0, 1.0)
        start = self.track.start
        x, y, theta = start.x, start.y, start.theta
        # Drawn only when on, after the bias, so a world without them keeps its random stream.
        if w.start_offset > 0:
            off = float(self.rng.uniform(-w.start_offset, w.start_offset))
            x, y = x - off * math.sin(theta), y + off * math.cos(theta)
        if w.start_heading_deg > 0:
            theta += math.radians(float(self.rng.uniform(-w.start_heading_deg,
                                                         w.start_heading_deg)))  # fmt: skip
        self._place(x, y, theta)
        self._pose = self.robot.pose
        self._locate_at(self.track.start_s)  # the start pose's camera sits over start_s
        if w.start_offset > 0 or w.start_heading_deg > 0:
            self._locate(full=False)  # moved off it: the nearest edge, searched around start_s
        return self._observe(reward_value=0.0, terminated=False, truncated=False)

    def place(self, x: float, y: float, theta: float) -> StepResult:
        """Put the robot at a pose, at rest with no pending command, and observe it there.

        For tests and tools: time does not advance. The reward is the pose's reward (as for a
        moving action); ``terminated`` is True when the line is not visible from there.

        :param x: axle centre, metres
        :param y: axle centre, metres
        :param theta: heading, radians
        """
        if self._needs_reset:
            self.reset()
        self._place(x, y, theta)
        self._locate(full=True)
        result = self._observe(reward_value=None, terminated=False, truncated=False, action=1)
        self._needs_reset = result.terminated
        return result

    def step(self, action: int) -> StepResult:
        """Apply one action for one 0.2 s control step.

        :param action: index into ``protocol.actions.ACTIONS`` (0..8)
        :raises ValueError: action outside 0..8 (the state is unchanged)
        :raises RuntimeError: called before ``reset()`` or after a terminated/truncated step
        """
        if isinstance(action, bool) or not isinstance(action, int | np.integer):
            raise ValueError(f"action must be an integer in 0..{N_ACTIONS - 1}, got {action!r}")
        action = int(action)
        if not 0 <= action < N_ACTIONS:
            raise ValueError(f"action must be an integer in 0..{N_ACTIONS - 1}, got {action!r}")
        if self._needs_reset:
            raise RuntimeError("call reset() first (the episode has ended or never started)")
        w = self.world
        if w.latency_steps > 0:
            self._pending.append(action)
            applied = self._pending.popleft()
        else:
            applied = action
        left, right = ACTIONS[applied]
        if w.crossed_wheels:
            left, right = right, left
        gl = w.motor_gains[0] * self._gains[0]
        gr = w.motor_gains[1] * self._gains[1]
        if w.wheel_noise > 0:
            nl, nr = self.rng.standard_normal(2)
            gl *= 1.0 + w.wheel_noise * float(nl)
            gr *= 1.0 + w.wheel_noise * float(nr)
        tl, tr = left * gl, right * gr
        wl, wr = self._wheels
        el, er = wl - tl, wr - tr
        lag = self._lag_mean
        self.robot.drive([tl + el * m for m in lag], [tr + er * m for m in lag], self._dt)
        end = self._lag_end
        self._wheels = (tl + el * end, tr + er * end)
        self.sim_time += CONTROL_PERIOD
        self._steps += 1
        self._locate(full=False)
        truncated = not self.track.closed and self._s_abs() >= self.track.length - END_MARGIN
        result = self._observe(
            reward_value=None, terminated=False, truncated=truncated, action=action
        )
        if result.terminated or result.truncated:
            self._needs_reset = True
        return result

    def state(self) -> dict[str, Any]:
        """What changes as the simulation runs, as plain data: :meth:`restore` puts it back into
        a Simulation made with the same track and world (what derives from those, the floor
        included, is made again by the constructor)."""
        return {
            "track": self.track.fingerprint(),
            "robot": self.robot.state(),
            "rng": self.rng.bit_generator.state,
            "sim_time": self.sim_time,
            "needs_reset": self._needs_reset,
            "pose": self._pose,
            "pending": list(self._pending),
            "gains": self._gains,
            "wheels": self._wheels,
            "seg": self._seg,
            "t": self._t,
            "lap": self._lap,
            "steps": self._steps,
        }

    def restore(self, state: dict[str, Any]) -> None:
        """Continue from :meth:`state`, bit for bit.

        :raises ValueError: malformed state, or one made on another track's geometry.
        """
        if not isinstance(state, dict):
            raise ValueError("sim: expected a mapping")
        if state.get("track") != self.track.fingerprint():
            raise ValueError(f"sim.track: the checkpoint's track is not {self.track.name!r} as "
                             f"it is now ({self.track.source})")  # fmt: skip
        rng = np.random.default_rng(0)
        try:
            rng.bit_generator.state = state["rng"]
        except (KeyError, TypeError, ValueError) as exc:
            raise ValueError(f"sim.rng: not a generator state ({exc})") from None
        pending = state.get("pending")
        if not isinstance(pending, list) or len(pending) != self.world.latency_steps:
            raise ValueError(f"sim.pending: expected {self.world.latency_steps} actions")
        if not all(_index(a, N_ACTIONS) for a in pending):
            raise ValueError(f"sim.pending: expected {self.world.latency_steps} actions")
        for name in ("seg", "lap", "steps"):
            if not _index(state.get(name), self._n_seg if name == "seg" else None):
                raise ValueError(f"sim.{name}: expected a valid index, got {state.get(name)!r}")
        needs_reset = state.get("needs_reset")
        if not isinstance(needs_reset, bool):
            raise ValueError("sim.needs_reset: expected a bool")
        (sim_time,) = expect_floats(state.get("sim_time"), 1, "sim.sim_time")
        (t,) = expect_floats(state.get("t"), 1, "sim.t")
        pose = expect_floats(state.get("pose"), 3, "sim.pose")
        gains = expect_floats(state.get("gains"), 2, "sim.gains")
        wheels = expect_floats(state.get("wheels"), 2, "sim.wheels")
        self.robot.restore(state.get("robot"))
        self.rng = rng
        self.sim_time = sim_time
        self._needs_reset = needs_reset
        self._pose = (pose[0], pose[1], pose[2])
        self._pending = deque(pending)
        self._gains = (gains[0], gains[1])
        self._wheels = (wheels[0], wheels[1])
        self._seg, self._t, self._lap, self._steps = state["seg"], t, state["lap"], state["steps"]

    # -- internals --------------------------------------------------------------------------

    def _place(self, x: float, y: float, theta: float) -> None:
        self.robot.place(x, y, theta)
        self._pending = deque([NO_MOVEMENT] * self.world.latency_steps)
        self._wheels = (0.0, 0.0)
        self._steps = 0
        self._lap = 0
        self._needs_reset = False

    def _camera(self) -> tuple[float, float]:
        x, y, theta = self._pose = self.robot.pose
        return x + CAMERA_AHEAD * math.cos(theta), y + CAMERA_AHEAD * math.sin(theta)

    def _locate(self, full: bool) -> None:
        """Update the polyline edge under the camera (and the lap count on closed tracks).

        After a reset or a placement all edges are searched (numpy); after a step only a few
        around the last one, in plain Python, which is cheaper than numpy for ten edges.
        """
        cx, cy = self._camera()
        n = self._n_seg
        if full:
            p0 = self.track.points[:-1]
            rel_x, rel_y = cx - p0[:, 0], cy - p0[:, 1]
            dx, dy = self._seg_dir[:, 0], self._seg_dir[:, 1]
            t = np.clip(rel_x * dx + rel_y * dy, 0.0, self._seg_len)
            k = int(np.argmin((rel_x - t * dx) ** 2 + (rel_y - t * dy) ** 2))
            self._seg, self._t = k, float(t[k])
            return
        px, py, ux, uy, ln = self._lists
        closed = self.track.closed
        centre = self._seg
        while True:  # re-centre the window until the best edge is not on its border
            lo, hi = centre - _SEARCH_BACK, centre + _SEARCH_AHEAD
            if not closed:
                lo, hi = max(lo, 0), min(hi, n - 1)
            best, best_j, best_i, best_t = math.inf, centre, centre % n, 0.0
            for j in range(lo, hi + 1):
                i = j % n
                rx, ry = cx - px[i], cy - py[i]
                along = rx * ux[i] + ry * uy[i]
                along = 0.0 if along < 0.0 else (ln[i] if along > ln[i] else along)
                ex, ey = rx - along * ux[i], ry - along * uy[i]
                d2 = ex * ex + ey * ey
                if d2 < best:
                    best, best_j, best_i, best_t = d2, j, i, along
            at_border = (best_j == lo and (closed or lo > 0)) or (
                best_j == hi and (closed or hi < n - 1)
            )
            if not at_border or abs(best_j - self._seg) > n // 4:
                break
            centre = best_j
        if closed:
            if best_i < self._seg - n // 2:
                self._lap += 1
            elif best_i > self._seg + n // 2:
                self._lap -= 1
        self._seg, self._t = best_i, best_t

    def _locate_at(self, s: float) -> None:
        """Set the polyline edge under the camera from a known arc length (cheap, for resets)."""
        cum = self.track.cumulative
        if self.track.closed:
            s %= self.track.length
        i = int(np.searchsorted(cum, s, side="right")) - 1
        self._seg = min(max(i, 0), self._n_seg - 1)
        self._t = s - float(cum[self._seg])

    def _s_abs(self) -> float:
        """Arc length under the camera, unwrapped over laps."""
        return self._lap * self.track.length + float(self.track.cumulative[self._seg]) + self._t

    def _observe(
        self, reward_value: float | None, terminated: bool, truncated: bool, action: int = 1
    ) -> StepResult:
        x, y, theta = self._pose  # read by _locate/_locate_at's caller just before
        coverage = sample_coverage(self.floor, x, y, theta)
        sigma = self.world.camera_noise
        noise = None
        if sigma > 0:
            noise = self.rng.standard_normal((HEIGHT, WIDTH), dtype=np.float32)
            noise *= np.float32(sigma)
        image = colour(coverage, self.scene, noise)
        d = detect_left_edge(image, self.scene)
        if reward_value is None:
            reward_value, terminated = reward(d, action)
        if terminated:
            truncated = False  # a lost line is a failure even at the end of the track
        progress = self._s_abs() - self._s0
        if self.track.closed and self._lap == 0 and progress < -0.5 * self.track.length:
            progress += self.track.length  # the start lies just before the wrap point
        return StepResult(
            image=image,
            reward=float(reward_value),
            terminated=terminated,
            truncated=truncated,
            deviation=d,
            normalised_deviation=normalised_deviation(d),
            pose=(x, y, theta),
            progress=progress,
            laps=progress / self.track.length,
            sim_time=self.sim_time,
            episode_step=self._steps,
            wheel_speeds=self._wheels,
        )


def _index(value: Any, size: int | None) -> bool:
    """``value`` is an int (not a bool), in 0..size-1 when a size is given."""
    if isinstance(value, bool) or not isinstance(value, int):
        return False
    return size is None or 0 <= value < size
