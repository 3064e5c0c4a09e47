"""The interface of a shift detector, the per-step signal it reads, and the registry of detectors.

With ``[learner] boundaries = "detected"`` the learner does not read the frames' sub-task fields
to drive its agent's hooks: after every update it hands the detector the step's
:class:`StepSignal` (the reward, the update's loss, a statistic of the image: the learner's own
stream), and a ``True`` from :meth:`Detector.update` ends the agent's current task and starts the
next. A detector is one file in this package defining a :class:`Detector` subclass decorated with
``@register("name")``; its config keys are the fields of its :attr:`Detector.settings` dataclass
(flat in ``[learner]``, prefixed by the detector's short name), checked by
:meth:`Detector.check_config`. Detectors are deterministic (no random draws) and keep their state
as plain numbers and lists (:meth:`Detector.state_dict`), so a resumed learner decides as an
uninterrupted one.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any, ClassVar, TypeVar

import numpy as np

from services.common.config_file import ConfigError
from services.learner.registry import Registry
from services.policy.observation import FrameStack

SIGNALS = ("reward", "loss", "luma")
"""The scalars a detector may watch: the step's reward, the update's loss (a deep agent's mean
loss, a Q-table's absolute TD error), the mean luma of the step's 5 x 100 grey image."""


@dataclass(frozen=True)
class StepSignal:
    """What the learner saw at one training step.

    :param reward: the step's reward.
    :param loss: the step's last update's loss (None where the agent reported none).
    :param luma: the mean of the step's grey image, in [0, 255].
    """

    reward: float
    loss: float | None
    luma: float

    def get(self, name: str) -> float | None:
        """The scalar ``name`` (one of :data:`SIGNALS`), None where it is missing."""
        if name == "reward":
            return self.reward
        if name == "loss":
            return self.loss
        if name == "luma":
            return self.luma
        raise ValueError(f"signal: unknown {name!r}; expected one of {', '.join(SIGNALS)}")


def mean_luma(image: np.ndarray) -> float:
    """The mean luma of a uint8 (5, 100, 3) RGB image, with the weights the agents' grey frames
    use (``services.policy.observation.FrameStack.gray``)."""
    return float(FrameStack.gray(image).mean())


class Detector:
    """A change detector on the learner's stream; the base class never fires.

    :param settings: the detector's settings (an instance of :attr:`settings`, or None).
    """

    name = "base"
    settings: ClassVar[type[Any] | None] = None
    """A dataclass of the config keys this detector adds (names, types, defaults), or None."""

    @classmethod
    def check_config(cls, values: Mapping[str, Any]) -> None:
        """Check the detector's settings ``values`` (its settings dataclass's fields).

        :raises ConfigError: naming the bad field.
        """

    def __init__(self, settings: Any = None) -> None:
        self.steps = 0
        """Signals offered (finite or not)."""
        self.rejected = 0
        """Signals refused: the watched value missing or not finite (counted, not fed)."""

    def update(self, signal: StepSignal) -> bool:
        """Take one step's signal; True when a shift is detected at this step."""
        self.steps += 1
        return False

    def watched(self, signal: StepSignal, name: str) -> float | None:
        """The finite value ``name`` of ``signal``, or None (counted in :attr:`rejected`)."""
        value = signal.get(name)
        if value is None or not math.isfinite(value):
            self.rejected += 1
            return None
        return float(value)

    def state_dict(self) -> dict[str, Any]:
        """The detector's state as plain data (ints, floats, lists of floats)."""
        return {"steps": self.steps, "rejected": self.rejected}

    def load_state_dict(self, state: Mapping[str, Any]) -> None:
        """Restore :meth:`state_dict`.

        :raises ValueError: a missing or mistyped entry (named).
        """
        self.steps = state_int(state, "steps")
        self.rejected = state_int(state, "rejected")


DETECTORS: Registry[type[Detector]] = Registry("detector")
"""detector name -> Detector class (filled by ``@register`` as the modules are imported); the
values ``detector`` may take."""

D = TypeVar("D", bound=type[Detector])


def register(name: str) -> Callable[[D], D]:
    """Class decorator: add a detector to :data:`DETECTORS` under ``name``."""

    def deco(cls: D) -> D:
        DETECTORS.add(name, cls)
        cls.name = name
        return cls

    return deco


def make_detector(name: str, values: Mapping[str, Any]) -> Detector:
    """The detector ``name`` with its settings ``values`` (checked first).

    :raises ConfigError: an unknown detector or a bad setting (named).
    """
    if name not in DETECTORS:
        raise ConfigError.of_field(
            "detector", f"unknown value {name!r}; expected one of {DETECTORS.known()}"
        )
    cls = DETECTORS[name]
    cls.check_config(values)
    return cls(None if cls.settings is None else cls.settings(**values))


# -- checks shared by the detectors -----------------------------------------------------------
def check_signal(field: str, value: Any, allowed: tuple[str, ...] = SIGNALS) -> None:
    """``value`` of ``field`` is one of ``allowed``.

    :raises ConfigError: naming ``field``.
    """
    if value not in allowed:
        raise ConfigError.of_field(
            field, f"unknown signal {value!r}; expected one of {', '.join(allowed)}"
        )


def state_int(state: Mapping[str, Any], key: str) -> int:
    """``state[key]`` as an int.

    :raises ValueError: missing or not an int.
    """
    value = state.get(key)
    if not isinstance(value, int) or isinstance(value, bool):
        raise ValueError(f"detector.{key}: expected an int, got {value!r}")
    return value


def state_float(state: Mapping[str, Any], key: str) -> float:
    """``state[key]`` as a float (a JSON int accepted).

    :raises ValueError: missing or not a number.
    """
    value = state.get(key)
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise ValueError(f"detector.{key}: expected a number, got {value!r}")
    return float(value)


def state_floats(state: Mapping[str, Any], key: str) -> list[float]:
    """``state[key]`` as a list of floats.

    :raises ValueError: missing, not a list, or holding a non-number.
    """
    value = state.get(key)
    if not isinstance(value, list):
        raise ValueError(f"detector.{key}: expected a list, got {type(value).__name__}")
    out = []
    for v in value:
        if isinstance(v, bool) or not isinstance(v, int | float):
            raise ValueError(f"detector.{key}[]: expected a number, got {v!r}")
        out.append(float(v))
    return out
