"""The checks of a learner's config fields, shared by the config and the methods' own settings
(in a module of their own: a method checks its fields without importing the config, which
imports the method registry)."""

from __future__ import annotations

import math
from typing import Any

from services.common.config_file import ConfigError

MAX_PERIOD = 10**9
"""Largest period in steps (target copies, snapshots, checkpoints, re-scoring, references)."""

MAX_MEMORY = 1_000_000
"""Largest memory in transitions: a transition holds two frame stacks (3 kB with 3 frames), so
10**6 of them are 3 GB."""


def check_number(name: str, value: Any, minimum: float | None = None) -> float:
    """``value`` of field ``name``, checked to be a finite number >= ``minimum``.

    :raises ConfigError: naming ``name``.
    """
    if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
        raise ConfigError.of_field(name, f"must be a finite number, got {value!r}")
    if minimum is not None and value < minimum:
        raise ConfigError.of_field(name, f"must be >= {minimum}, got {value}")
    return float(value)


def check_int(name: str, value: Any, low: int, high: int) -> int:
    """``value`` of field ``name``, checked to be an integer in low..high.

    :raises ConfigError: naming ``name``.
    """
    if not isinstance(value, int) or isinstance(value, bool) or not low <= value <= high:
        raise ConfigError.of_field(name, f"must be an integer in {low}..{high}, got {value!r}")
    return value
