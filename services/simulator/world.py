"""World fidelity: the knobs that make the simulated robot as hard to drive as the study's.

docs/WORLD.md, "World fidelity": a world with instant wheels and no latency is nearly trivial (a
33-state Q-table reaches ~94% of the maximum reward on every track), which would make a
continual-learning study meaningless. Each knob below has "off" meaning the ideal world;
``named_world("ideal")`` has all of them off.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

from services.common.config_file import MAX_START_HEADING_DEG, MAX_START_OFFSET
from services.simulator.scenes import SCENES


@dataclass(frozen=True)
class WorldConfig:
    """How the simulated world behaves. Defaults are the ``default`` world of docs/WORLD.md."""

    latency_steps: int = 1
    """Actuation latency in control steps: the command chosen from frame t reaches the wheels this
    many steps later, the previous command holding meanwhile. 1 (0.2 s) because a 5 Hz loop that
    publishes a command and reads the latest cached image sees a frame taken before its last
    command acted. 0 = off."""
    motor_time_constant: float = 0.1
    """Seconds; each wheel speed follows its command as a first-order lag, integrated exactly in
    the physics substeps. 0.1 s (about 1 m/s^2 to reach 0.1 m/s) as micro-metal gear motors or a
    diff-drive plugin give. 0 = wheels reach the command at once."""
    wheel_noise: float = 0.1
    """Relative standard deviation of the multiplicative Gaussian noise on each wheel's speed,
    drawn once per control step: the 3pi runs open-loop PWM without encoders. 0 = off."""
    wheel_bias: float = 0.05
    """Per-episode gain mismatch: at each reset each wheel's gain is 1 + U(-b, b) (motor
    mismatch). 0 = off."""
    camera_noise: float = 8.0
    """Standard deviation, in grey levels, of Gaussian noise added to every camera pixel (the same
    value on the three channels, so the grey image sees exactly this sigma) before edge detection:
    a cheap camera. 0 = off."""
    substeps: int = 10
    """Physics substeps per 0.2 s control step. 10 (20 ms) resolves the 0.1 s motor lag and keeps
    the heading error of the Euler integration below 0.1 mrad per substep at the top turn rate;
    more costs speed and changes nothing measurable."""
    motor_gains: tuple[float, float] = (1.0, 1.0)
    """(left, right) gain of each physical motor, for sub-task shifts (e.g. a weak right motor,
    0.5). Applied after ``crossed_wheels``."""
    crossed_wheels: bool = False
    """Left and right motor wires swapped: the same image needs the mirrored action (a sub-task
    shift that changes what the image calls for, docs/WORLD.md "Schedules")."""
    scene: str = "default"
    """Name of the scene (line and floor colours, polarity): see ``scenes.SCENES``."""
    start_offset: float = 0.0
    """Metres; at each reset the robot starts U(-s, s) to the left of the track's start pose,
    perpendicular to its heading (positive: to its left), so episodes do not all begin alike.
    At most :data:`MAX_START_OFFSET`. 0 = off (nothing drawn)."""
    start_heading_deg: float = 0.0
    """Degrees; at each reset the start heading is turned by U(-h, h) about the axle. At most
    :data:`MAX_START_HEADING_DEG`. 0 = off (nothing drawn)."""


_WORLDS: dict[str, WorldConfig] = {
    "default": WorldConfig(),
    "ideal": WorldConfig(
        latency_steps=0, motor_time_constant=0.0, wheel_noise=0.0, wheel_bias=0.0, camera_noise=0.0
    ),
}

FIELDS: tuple[str, ...] = tuple(f.name for f in dataclasses.fields(WorldConfig))
"""Names accepted by :func:`apply_overrides`."""


def named_world(name: str) -> WorldConfig:
    """A named world: ``default`` (docs/WORLD.md's fidelity knobs) or ``ideal`` (all knobs off).

    :param name: world name
    :raises ValueError: unknown name, listing the known ones
    """
    try:
        return _WORLDS[name]
    except KeyError:
        raise ValueError(f"unknown world {name!r}; known worlds: {', '.join(_WORLDS)}") from None


def known_worlds() -> list[str]:
    """Names accepted by :func:`named_world`."""
    return list(_WORLDS)


def _nonneg(key: str, value: Any) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
        raise ValueError(f"world override {key!r}: expected a finite number, got {value!r}")
    if value < 0:
        raise ValueError(f"world override {key!r}: must be >= 0, got {value!r}")
    return float(value)


MAX_LATENCY_STEPS = 100
"""Largest ``latency_steps`` (20 s of delay: far beyond any real loop)."""
MAX_SUBSTEPS = 1000
"""Largest ``substeps`` (0.2 ms physics steps; more would only slow the simulator down)."""


def _int(key: str, value: Any, minimum: int, maximum: int) -> int:
    if isinstance(value, bool) or not isinstance(value, int) or not minimum <= value <= maximum:
        raise ValueError(
            f"world override {key!r}: expected an integer in {minimum}..{maximum}, got {value!r}"
        )
    return value


def _validate(key: str, value: Any) -> Any:
    if key == "latency_steps":
        return _int(key, value, 0, MAX_LATENCY_STEPS)
    if key == "substeps":
        return _int(key, value, 1, MAX_SUBSTEPS)
    if key in ("motor_time_constant", "wheel_noise", "camera_noise"):
        return _nonneg(key, value)
    if key == "wheel_bias":
        b = _nonneg(key, value)
        if b >= 1:
            raise ValueError(f"world override {key!r}: must be < 1, got {value!r}")
        return b
    if key in ("start_offset", "start_heading_deg"):
        top = MAX_START_OFFSET if key == "start_offset" else MAX_START_HEADING_DEG
        v = _nonneg(key, value)
        if v > top:
            raise ValueError(f"world override {key!r}: at most {top:g}, got {value!r}")
        return v
    if key == "motor_gains":
        if isinstance(value, str | bytes) or not hasattr(value, "__len__") or len(value) != 2:
            raise ValueError(f"world override {key!r}: expected [left, right], got {value!r}")
        return (_nonneg(f"{key}[0]", value[0]), _nonneg(f"{key}[1]", value[1]))
    if key == "crossed_wheels":
        if not isinstance(value, bool):
            raise ValueError(f"world override {key!r}: expected true or false, got {value!r}")
        return value
    if key == "scene":
        if value not in SCENES:
            known = ", ".join(SCENES)
            raise ValueError(
                f"world override 'scene': unknown scene {value!r}; known scenes: {known}"
            )
        return value
    raise AssertionError(key)  # pragma: no cover - FIELDS and this function must agree


def apply_overrides(world: WorldConfig, mapping: Mapping[str, Any] | None) -> WorldConfig:
    """Return ``world`` with the given fields replaced, after validating every value.

    :param world: the base world
    :param mapping: field name -> value (plain data, e.g. from a TOML config or a sub-task)
    :raises ValueError: unknown key (listing the known ones) or invalid value (naming the key)
    """
    if not mapping:
        return world
    unknown = sorted(set(mapping) - set(FIELDS))
    if unknown:
        raise ValueError(
            f"unknown world override(s) {', '.join(map(repr, unknown))}; known: {', '.join(FIELDS)}"
        )
    return dataclasses.replace(world, **{k: _validate(k, v) for k, v in mapping.items()})


# -- mixed settings ----------------------------------------------------------------------------

MIX_KEYS: tuple[str, ...] = ("mix", "mix_period")
"""The reserved override keys of a mixed setting: ``mix``, a list of override mappings (one
world each), and ``mix_period``, the steps spent on each before the next (round robin)."""
MIN_MIX, MAX_MIX = 2, 16
"""Entries of a ``mix`` (one entry is a plain setting; more than 16 would be a schedule)."""
MAX_MIX_PERIOD = 10**9
"""Largest ``mix_period`` (beyond any sub-task's steps)."""


def split_mix(overrides: Mapping[str, Any]) -> tuple[list[dict[str, Any]], int] | None:
    """A mixed setting's entries, each as the full overrides of its world (the keys shared by
    every entry, the entry's own on top), and its period; None for a setting without ``mix``.

    Only the mix's structure is checked here; each entry's values are the world's to check
    (:func:`mix_worlds`).

    :param overrides: the setting's overrides, as given
    :raises ValueError: naming ``mix``, ``mix_period`` or the entry (``mix[i]``)
    """
    if "mix" not in overrides and "mix_period" not in overrides:
        return None
    if "mix" not in overrides:
        raise ValueError("world override 'mix_period': given without 'mix' (the list of settings)")
    if "mix_period" not in overrides:
        raise ValueError("world override 'mix': needs 'mix_period' (steps on each entry)")
    entries = overrides["mix"]
    if not isinstance(entries, list | tuple) or not MIN_MIX <= len(entries) <= MAX_MIX:
        raise ValueError(
            f"world override 'mix': expected a list of {MIN_MIX}..{MAX_MIX} override mappings, "
            f"got {str(entries)[:80]}"
        )
    period = _int("mix_period", overrides["mix_period"], 1, MAX_MIX_PERIOD)
    shared = {k: v for k, v in overrides.items() if k not in MIX_KEYS}
    out = []
    for i, entry in enumerate(entries):
        if not isinstance(entry, Mapping):
            raise ValueError(
                f"world override 'mix[{i}]': expected a mapping of overrides, got {str(entry)[:80]}"
            )
        nested = [k for k in MIX_KEYS if k in entry]
        if nested:
            raise ValueError(f"world override 'mix[{i}]': {nested[0]!r} cannot be nested")
        out.append({**shared, **entry})
    return out, period


def mix_worlds(
    base: WorldConfig, overrides: Mapping[str, Any] | None
) -> tuple[tuple[WorldConfig, ...], int]:
    """The worlds a setting runs and the steps on each: ``((world,), 0)`` for a plain setting,
    the mix's worlds in order and ``mix_period`` for a mixed one.

    :param base: the world every entry's overrides apply to
    :param overrides: the setting's overrides (plain data), ``mix`` and ``mix_period`` included
    :raises ValueError: as :func:`apply_overrides`, an entry's error naming it (``mix[i]``)
    """
    mixed = split_mix(overrides) if overrides else None
    if mixed is None:
        return (apply_overrides(base, overrides),), 0
    entries, period = mixed
    assert overrides is not None
    # The shared keys first, so that their error names no entry.
    apply_overrides(base, {k: v for k, v in overrides.items() if k not in MIX_KEYS})
    worlds = []
    for i, entry in enumerate(entries):
        try:
            worlds.append(apply_overrides(base, entry))
        except (ValueError, TypeError) as exc:
            raise ValueError(f"mix[{i}]: {exc}") from None
    return tuple(worlds), period
