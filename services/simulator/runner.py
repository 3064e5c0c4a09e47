"""Environment bookkeeping between the simulation and the wire: frames, episodes, sub-tasks.

Pure logic (no Zenoh): an :class:`EnvRunner` owns one environment instance, turns each executed
action into the messages to publish, in order, and knows which frame awaits a command. The node
only moves those messages over Zenoh, so the same runner serves lockstep and realtime clocks.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from protocol.actions import CONTROL_PERIOD
from protocol.codec import decode, encode
from protocol.messages import Frame, SubtaskEvent, SubtaskKind
from services.simulator.sim import Simulation, StepResult
from services.simulator.world import (
    FIELDS,
    MAX_MIX,
    MIN_MIX,
    WorldConfig,
    apply_overrides,
    mix_worlds,
)


@dataclass(frozen=True)
class Phase:
    """One stretch of an environment's life on one setting (or a mix of settings)."""

    track: str
    """Track name (or path) the simulation loads."""
    world: WorldConfig
    """World for this phase (sub-task overrides applied); a mixed phase's first entry."""
    steps: int | None
    """Actions to execute in this phase; None = until closed (evaluation envs)."""
    overrides: dict[str, Any] = field(default_factory=dict)
    """The sub-task's overrides as given, carried by sub-task events."""
    mix: tuple[WorldConfig, ...] = ()
    """A mixed phase's worlds, run in turn for ``mix_period`` steps each (round robin, from the
    first); empty for a phase on one world."""
    mix_period: int = 0
    """Steps on each entry of ``mix`` before the next (0 without a mix)."""

    def __post_init__(self) -> None:
        if bool(self.mix) != (self.mix_period > 0):
            raise ValueError("phase: a mix needs a mix_period >= 1, and a mix_period a mix")

    @classmethod
    def of(cls, track: str, base: WorldConfig, steps: int | None,
           overrides: dict[str, Any]) -> Phase:  # fmt: skip
        """The phase of a setting: ``base`` with ``overrides`` applied, mixed when they hold a
        ``mix`` (:func:`~services.simulator.world.mix_worlds`).

        :param track: track name or path
        :param base: the world the overrides apply to
        :param steps: actions in the phase (None: until closed)
        :param overrides: the setting's overrides as plain data, kept for the events
        :raises ValueError: an override the world refuses, naming it
        """
        worlds, period = mix_worlds(base, overrides)
        mix = worlds if period else ()
        return cls(track, worlds[0], steps, overrides, mix, period)

    def entry(self, phase_steps: int) -> int:
        """The mix entry that runs the step after ``phase_steps`` steps of the phase (0 without
        a mix)."""
        if not self.mix:
            return 0
        return (phase_steps // self.mix_period) % len(self.mix)

    def switches_after(self, phase_steps: int) -> bool:
        """Whether a mixed phase moves to its next entry once ``phase_steps`` steps are done."""
        return bool(self.mix) and phase_steps > 0 and phase_steps % self.mix_period == 0

    def to_data(self) -> dict[str, Any]:
        """As plain data (the mix keys only for a mixed phase, so others keep their form)."""
        world = dataclasses.asdict(self.world)
        data: dict[str, Any] = {"track": self.track, "world": world, "steps": self.steps,
                                "overrides": self.overrides}  # fmt: skip
        if self.mix:
            data["mix"] = [dataclasses.asdict(w) for w in self.mix]
            data["mix_period"] = self.mix_period
        return data

    @classmethod
    def from_data(cls, data: Any) -> Phase:
        """Inverse of :meth:`to_data`, every world field validated.

        :raises ValueError: malformed data.
        """
        if not isinstance(data, dict):
            raise ValueError("phase: expected a mapping")
        track, world, steps, overrides = (data.get(k) for k in _PHASE_FIELDS)
        if not isinstance(track, str) or not isinstance(overrides, dict):
            raise ValueError("phase: expected a track name and a mapping of overrides")
        if steps is not None and (isinstance(steps, bool) or not isinstance(steps, int)):
            raise ValueError(f"phase.steps: expected an int or None, got {steps!r}")
        phase = cls(track, _world_of(world, "phase.world"), steps, overrides)
        if "mix" not in data and "mix_period" not in data:
            return phase
        mix, period = data.get("mix"), data.get("mix_period")
        if not isinstance(mix, list) or not MIN_MIX <= len(mix) <= MAX_MIX:
            raise ValueError(f"phase.mix: expected a list of {MIN_MIX}..{MAX_MIX} worlds")
        if isinstance(period, bool) or not isinstance(period, int) or period < 1:
            raise ValueError(f"phase.mix_period: expected an int >= 1, got {period!r}")
        worlds = tuple(_world_of(w, f"phase.mix[{i}]") for i, w in enumerate(mix))
        if worlds[0] != phase.world:
            raise ValueError("phase.world: expected the mix's first world")
        return dataclasses.replace(phase, mix=worlds, mix_period=period)


_PHASE_FIELDS = ("track", "world", "steps", "overrides")


def _world_of(data: Any, where: str) -> WorldConfig:
    if not isinstance(data, dict) or set(data) != set(FIELDS):
        raise ValueError(f"{where}: expected every world field")
    return apply_overrides(WorldConfig(), data)


def phase_seed(seed: int, stream: str, index: int) -> int:
    """A phase's seed from the base seed, a stream name and the phase index (stable across runs).

    The stream (``train`` or ``eval``) keeps the training and evaluation worlds apart even when
    their base seeds coincide.
    """
    words = [seed, index, *stream.encode("utf-8")]
    return int(np.random.SeedSequence(words).generate_state(1, dtype=np.uint64)[0] >> 1)


Message = Frame | SubtaskEvent


class EnvRunner:
    """One environment instance: a sequence of phases, published as frames and sub-task events.

    :param env_id: the env id in keys and messages (``train``, ``eval-0``, ...).
    :param phases: the phases in order; sub-task events are published only when ``announce``.
    :param seed: base seed.
    :param announce: publish sub-task start/end events (the training env's schedule).
    :param stream: seed stream name (see :func:`phase_seed`).
    """

    def __init__(
        self,
        env_id: str,
        phases: list[Phase],
        seed: int,
        *,
        announce: bool = False,
        stream: str = "train",
    ) -> None:
        if not phases:
            raise ValueError("an environment needs at least one phase")
        self.env_id = env_id
        self.phases = phases
        self.seed = seed
        self.announce = announce
        self.stream = stream
        self.phase_index = 0
        self.seq = -1
        self.step_count = 0
        self.phase_steps = 0
        self.episode = -1
        self.episode_step = 0
        self.done = False
        self.pending: Frame | None = None
        self._sim: Simulation | None = None
        # A mixed phase's simulations by entry, made on first use (made again from the phase
        # after a restore: each is reset before it runs, so nothing of its past carries over).
        self._entry_sims: dict[int, Simulation] = {}

    # -- checkpoints ------------------------------------------------------------------------
    _COUNTERS = ("phase_index", "seq", "step_count", "phase_steps", "episode", "episode_step")

    def to_data(self) -> dict[str, Any]:
        """The runner as plain data: its phases, counters, pending frame (as the wire encodes
        it) and its simulation's :meth:`~Simulation.state`."""
        return {
            "env_id": self.env_id,
            "phases": [p.to_data() for p in self.phases],
            "seed": self.seed,
            "announce": self.announce,
            "stream": self.stream,
            **{name: getattr(self, name) for name in self._COUNTERS},
            "done": self.done,
            "pending": None if self.pending is None else encode(self.pending),
            "sim": None if self._sim is None else self._sim.state(),
        }

    @classmethod
    def from_data(cls, data: Any) -> EnvRunner:
        """Inverse of :meth:`to_data`: the runner continues bit for bit. The simulation is
        made again from its phase (track by name, world), then takes the stored state.

        :raises ValueError: malformed data (``ProtocolError`` for the pending frame).
        """
        if not isinstance(data, dict):
            raise ValueError("runner: expected a mapping")
        env_id, seed, stream = data.get("env_id"), data.get("seed"), data.get("stream")
        if not (isinstance(env_id, str) and isinstance(stream, str) and isinstance(seed, int)):
            raise ValueError("runner: expected env_id, seed and stream")
        phases = data.get("phases")
        if not isinstance(phases, list) or not phases:
            raise ValueError("runner.phases: expected a list of phases")
        announce, done = data.get("announce"), data.get("done")
        if isinstance(seed, bool) or not isinstance(announce, bool) or not isinstance(done, bool):
            raise ValueError("runner: expected an int seed and bools announce and done")
        runner = cls(env_id, [Phase.from_data(p) for p in phases], seed, announce=announce,
                     stream=stream)  # fmt: skip
        for name in cls._COUNTERS:
            value = data.get(name)
            if not isinstance(value, int) or isinstance(value, bool) or value < -1:
                raise ValueError(f"runner.{name}: expected an int, got {value!r}")
            setattr(runner, name, value)
        if runner.phase_index >= len(runner.phases) or runner.phase_index < 0:
            raise ValueError(f"runner.phase_index: {runner.phase_index} is not a phase")
        runner.done = done
        pending = data.get("pending")
        if pending is not None:
            if not isinstance(pending, bytes):
                raise ValueError("runner.pending: expected an encoded frame")
            runner.pending = decode(pending, Frame)
        sim = data.get("sim")
        if sim is not None:
            phase = runner.phases[runner.phase_index]
            entry = runner._entry()
            runner._sim = Simulation(phase.track, phase.mix[entry] if phase.mix else phase.world, 0)
            runner._sim.restore(sim)
            runner._entry_sims = {entry: runner._sim}
        return runner

    # -- life cycle -------------------------------------------------------------------------
    def start(self) -> list[Message]:
        """Open the first phase: its start event (if announced) and the first frame."""
        return self._open_phase()

    def apply(self, action: int) -> list[Message]:
        """Execute ``action`` on the pending frame; the messages to publish, in order. The
        step's frame carries ``action`` as its ``applied_action``.

        :raises ValueError: an action outside 0..8 (nothing changes).
        """
        if self.done or self._sim is None or self.pending is None:
            return []
        result = self._sim.step(action)
        self.step_count += 1
        self.phase_steps += 1
        self.episode_step += 1
        phase = self.phases[self.phase_index]
        phase_over = phase.steps is not None and self.phase_steps >= phase.steps
        # A mix's switch ends the episode as the phase's end does: cut short, not failed.
        switch = not phase_over and phase.switches_after(self.phase_steps)
        truncated = result.truncated or ((phase_over or switch) and not result.terminated)
        frame = self._frame(
            result, first=False, truncated=truncated, subtask_end=phase_over, applied=int(action)
        )
        out: list[Message] = [frame]
        if phase_over:
            out += self._close_phase()
            if self.phase_index + 1 < len(self.phases):
                self.phase_index += 1
                out += self._open_phase()
            else:
                self.done = True
                self.pending = None
                if self.announce:
                    out.append(self._event("schedule_done"))
            return out
        if switch:
            self._switch_entry()
        if result.terminated or truncated:
            out.append(self._reset_frame())
        else:
            self.pending = frame
        return out

    # -- internals --------------------------------------------------------------------------
    def _open_phase(self) -> list[Message]:
        phase = self.phases[self.phase_index]
        self._sim = Simulation(
            phase.track, phase.world, phase_seed(self.seed, self.stream, self.phase_index)
        )
        self._entry_sims = {0: self._sim}
        self.phase_steps = 0
        out: list[Message] = []
        if self.announce:
            out.append(self._event("start"))
        out.append(self._reset_frame())
        return out

    def _entry(self) -> int:
        """The mix entry the simulation runs now: the next step's, or the last step's once
        the schedule is done (no switch follows a phase's last step)."""
        phase = self.phases[self.phase_index]
        return phase.entry(self.phase_steps - 1 if self.done else self.phase_steps)

    def _switch_entry(self) -> None:
        """Move a mixed phase to the entry of its next step, on the same track."""
        assert self._sim is not None
        phase = self.phases[self.phase_index]
        entry = self._entry()
        sim = self._entry_sims.get(entry)
        if sim is None:
            sim = self._entry_sims[entry] = Simulation(phase.track, phase.mix[entry], 0)
        # One generator runs through the whole phase, the entries drawing from it in turn: the
        # phase is seeded once, and a checkpoint holds only the current simulation's state.
        sim.rng, sim.sim_time = self._sim.rng, self._sim.sim_time
        self._sim = sim

    def _close_phase(self) -> list[Message]:
        return [self._event("end")] if self.announce else []

    def _reset_frame(self) -> Frame:
        assert self._sim is not None
        result = self._sim.reset()
        self.episode += 1
        self.episode_step = 0
        frame = self._frame(result, first=True, truncated=False, subtask_end=False)
        self.pending = frame
        return frame

    def _frame(
        self,
        r: StepResult,
        *,
        first: bool,
        truncated: bool,
        subtask_end: bool,
        applied: int | None = None,
    ) -> Frame:
        self.seq += 1
        deviation = None if r.deviation is None else float(min(max(r.deviation, 0.0), 100.0))
        return Frame(
            env=self.env_id,
            seq=self.seq,
            step=self.step_count,
            subtask=self.phase_index,
            episode=self.episode,
            episode_step=self.episode_step,
            image=r.image,
            reward=0.0 if first else float(r.reward),
            terminated=False if first else bool(r.terminated),
            truncated=truncated,
            first=first,
            subtask_end=subtask_end,
            deviation=deviation,
            pose=(float(r.pose[0]), float(r.pose[1]), float(r.pose[2])),
            progress=float(r.progress),
            # The env's own clock: actions executed x the 5 Hz control step, monotonic across
            # episodes and phases (a timeline for recordings).
            sim_time=self.step_count * CONTROL_PERIOD,
            # Whatever chose it (a fresh command, or the realtime clock's held one): the
            # action this step really applied, so a learner builds the true transition.
            applied_action=applied,
        )

    def _event(self, kind: SubtaskKind) -> SubtaskEvent:
        phase = self.phases[self.phase_index]
        return SubtaskEvent(
            env=self.env_id,
            kind=kind,
            index=self.phase_index,
            track=phase.track,
            steps=phase.steps or 0,
            overrides=dict(phase.overrides),
            at_step=self.step_count,
            count=len(self.phases),
        )
