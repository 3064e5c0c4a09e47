"""Checks of a control request (``sim/control``) before the simulator acts on it.

Pure logic. A request comes from the network, so nothing in it is trusted: the env id must have
the evaluator's form, the track must be a name the simulator knows (a path from the network
could name any file on this host), every override must be a known world field within bounds
that keep a step cheap, and only so many envs may be open at once. A failed check is a refusal
naming the reason (``EnvControlReply(ok=False)``), never an exception in the service.
"""

from __future__ import annotations

import math
from collections.abc import Collection, Mapping
from typing import Any

from protocol.keys import TRAIN_ENV, is_eval_env_id
from services.common.config_file import MAX_START_HEADING_DEG, MAX_START_OFFSET
from services.simulator.world import FIELDS, MIX_KEYS, WorldConfig, mix_worlds, split_mix

MAX_EVAL_ENVS = 16
"""Evaluation envs open at once (the evaluator drives one at a time; a restart may leave one)."""

BOUNDS: dict[str, float] = {
    "latency_steps": 20,
    "substeps": 100,
    "motor_time_constant": 10.0,
    "wheel_noise": 10.0,
    "wheel_bias": 1.0,
    "camera_noise": 255.0,
    "motor_gains": 10.0,
    "start_offset": MAX_START_OFFSET,
    "start_heading_deg": MAX_START_HEADING_DEG,
}
"""Upper bounds of the numeric world overrides in a request (each also has its lower bound in
``world.apply_overrides``): beyond them a step costs without end (substeps, latency) or the
setting means nothing."""


class Refused(ValueError):
    """A request the simulator does not serve; the message is the reply's ``error``."""


def _bounded(key: str, value: Any) -> None:
    top = BOUNDS.get(key)
    if top is None:
        return
    values = value if isinstance(value, list | tuple) else [value]
    for v in values:
        number = isinstance(v, int | float) and not isinstance(v, bool)
        if number and (not math.isfinite(v) or v > top):
            raise Refused(f"world override {key!r}: at most {top:g} in a request, got {v!r}")


def _checked(overrides: Mapping[str, Any], where: str) -> None:
    """Known world fields, each within its request bound."""
    unknown = sorted(str(k) for k in set(overrides) - set(FIELDS))
    if unknown:
        raise Refused(f"{where}unknown world override(s) {', '.join(map(repr, unknown[:8]))}")
    for key, value in overrides.items():
        try:
            _bounded(key, value)
        except Refused as exc:
            raise Refused(f"{where}{exc}") from None


def check_open(
    env: str,
    track: str,
    overrides: Mapping[str, Any],
    *,
    base: WorldConfig,
    tracks: Collection[str],
    open_envs: Collection[str],
    max_envs: int = MAX_EVAL_ENVS,
) -> tuple[tuple[WorldConfig, ...], int]:
    """The worlds an ``open`` request asks for, after every check, and the steps on each: one
    world and 0, or a ``mix``'s worlds (at most ``world.MAX_MIX``, each entry checked as a
    request's overrides) and its ``mix_period``.

    :param tracks: the track names a request may name (the known ones, the schedule's own).
    :param open_envs: the evaluation envs open now (a re-open of one of them replaces it).
    :raises Refused: naming what is wrong.
    """
    check_env(env)
    if track not in tracks:
        raise Refused(f"unknown track {track[:80]!r}: a request names one of the known tracks")
    try:
        mixed = split_mix(overrides)
    except (ValueError, TypeError) as exc:
        raise Refused(str(exc)) from None
    _checked({k: v for k, v in overrides.items() if k not in MIX_KEYS}, "")
    for i, entry in enumerate(mixed[0] if mixed else []):
        _checked(entry, f"mix[{i}]: ")
    if env not in open_envs and len(open_envs) >= max_envs:
        raise Refused(f"{len(open_envs)} envs open already, at most {max_envs}")
    try:
        return mix_worlds(base, overrides)
    except (ValueError, TypeError, KeyError) as exc:
        raise Refused(str(exc)) from None


def check_env(env: str) -> None:
    """An env a request may open or close: the evaluator's (``eval-...``), never ``train``.

    :raises Refused: another id.
    """
    if env == TRAIN_ENV or env.startswith(f"{TRAIN_ENV}-"):
        raise Refused("the training env is mine")
    if not is_eval_env_id(env):
        raise Refused(f"env {env!r}: an evaluation env's id starts with 'eval-'")
