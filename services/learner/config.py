"""The learner's configuration: one typed dataclass, validated, built from a mapping.

Presets (``presets.py``) are instances of this class; every field can be overridden.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Collection, Mapping
from dataclasses import dataclass, fields
from typing import TYPE_CHECKING, Any

from services.common.config_file import ConfigError
from services.learner.agents import AGENTS
from services.learner.checks import MAX_MEMORY, MAX_PERIOD, check_int, check_number
from services.learner.epsilon import SCHEDULES
from services.policy.observation import MAX_FRAME_STACK

if TYPE_CHECKING:
    from services.learner.detectors.base import Detector
    from services.learner.strategies.base import Strategy

QTABLE_UPDATES = ("watkins", "speedy")
SPEEDY_ALPHAS = ("constant", "azar")
BOUNDARIES = ("announced", "detected", "none")


INT_RANGES: dict[str, tuple[int, int]] = {
    "n_bins": (1, 10_000),
    "batch_size": (1, 4096),
    "repeat_update": (1, 100),
    "buffer_size": (1, MAX_MEMORY),
    "target_update_period": (1, MAX_PERIOD),
    "frame_stack": (1, MAX_FRAME_STACK),
    "torch_threads": (1, 256),
    "snapshot_period": (0, MAX_PERIOD),
    "checkpoint_period": (0, MAX_PERIOD),
}
"""The range of every integer field but the methods' own, which their strategies check (the
upper bounds are typo guards: a stray digit must not allocate gigabytes or make a period that
never comes)."""


@dataclass
class LearnerConfig:
    """Everything that defines a learner. Defaults are the paper's DQN + ER baseline."""

    algorithm: str = "dqn"
    """A key of ``agents.AGENTS``: "qtable" (33-state table), "dqn" (plain target) or "double"
    (double-DQN target)."""
    qtable_update: str = "watkins"
    """Q-table update rule: "watkins" (original) or "speedy" (Azar et al. 2011)."""
    speedy_alpha: str = "constant"
    """Speedy Q-learning step size: "constant" (``lr``, as the paper) or "azar" (a_k = 1/(k+1),
    k = the number of earlier updates of that state-action pair)."""
    lr: float = 1e-2
    """Learning rate: Q-table step size (paper: 0.5, 0.1) or SGD rate (paper: 1e-2, 1e-3)."""
    gamma: float = 0.75
    """Discount factor (paper: 0.75)."""
    n_bins: int = 33
    """Q-table states: equal bins of the normalised deviation in [-1, 1] (paper: 33)."""
    batch_size: int = 16
    """Mini-batch: replayed samples per update for ER (paper: 8, 16); for none/GEM/A-GEM/NSR+ the
    current transition (paper: 1); NSR+ adds round(batch_size x replay_ratio) buffer samples."""
    repeat_update: int = 1
    """Gradient updates per environment step (paper: 1 without CL, 3 with CL)."""
    method: str = "er"
    """Replay / continual-learning method, a key of ``strategies.STRATEGIES``: "none", "er",
    "gem", "agem", "nsr" (NSR+), "ewc" (online EWC on ER), "er-gem", "er-agem" (ER's mini-batch
    projected as GEM's / A-GEM's against an episodic memory of ``episodic_size``)."""
    buffer_size: int = 10_000
    """Memory size M in transitions (paper: ER 10,000 / 30,000; GEM, A-GEM, NSR+ 1,000 / 3,000)."""
    memory_strength: float = 0.5
    """GEM's (and ER + GEM's) margin: the lower bound on the dual variables of the projection QP
    (paper: 0.5)."""
    memory_batch_size: int = 32
    """Transitions per reference gradient of GEM, A-GEM and their ER variants (A-GEM: drawn from
    the whole memory; GEM: from each past sub-task's partition); 0 = the whole memory/partition,
    as the original GEM. Not a paper value: the paper does not say; 32 keeps a CL step within a
    few milliseconds."""
    reference_period: int = 1
    """GEM, A-GEM and their ER variants: updates between fresh reference gradients of the memory;
    the updates in between reuse the last ones (1 = every update, the strict reading; 3 with
    ``repeat_update`` 3 = once per environment step, the three updates of one transition sharing
    them). A sample's reference gradient costs a batch-32 forward/backward, about 3x a batch-1
    update: see docs/METHODS.md."""
    replay_ratio: float = 1.0
    """NSR+: buffer samples mixed into each update, as a fraction of batch_size (paper: 1.0)."""
    nsr_rescore_period: int = 1
    """NSR+: steps between re-scoring the whole buffer's TD losses (1 = every step, the paper's
    reading; larger trades selection freshness for speed)."""
    target_update_period: int = 500
    """Environment steps between hard copies of the online network into the target network. The
    paper names no target network; 500 steps is short against a 50,000-step sub-task and long
    against the horizon of gamma = 0.75 (about 4 steps), as common DQN settings are."""
    epsilon_schedule: str = "inverse-task"
    """Exploration schedule, a key of ``epsilon.SCHEDULES``: "inverse-task" (1/t at sub-task t,
    then multiplicative decay)."""
    epsilon_min: float = 0.005
    """Exploration floor (paper: 0.005)."""
    epsilon_decay: float = 0.001
    """Per-step decay: epsilon <- max(epsilon_min, epsilon x (1 - epsilon_decay)) (paper: 0.001)."""
    frame_stack: int = 3
    """Frames stacked in the deep learners' state (paper: 3)."""
    huber_delta: float = 1.0
    """Huber loss threshold (1; the paper names only the Huber loss, docs/METHODS.md)."""
    torch_threads: int = 1
    """torch intra-op threads, and numpy's BLAS threads alike (1: the machine is shared and
    batch-1 work does not scale)."""
    snapshot_period: int = 10_000
    """Environment steps between periodic policy snapshots, each evaluated greedily for
    ``[evaluator].curve_steps`` steps: the learning curve (0 = only at sub-task ends). With the
    default 500 curve steps the curve's evaluations are 5% of the training steps, each no
    dearer than a training step (no update): at most about 5% of the training's cost
    (docs/CONFIG.md)."""
    checkpoint_period: int = 10_000
    """Environment steps between checkpoints of the whole learner state (0 = off)."""
    act_first: bool = False
    """Act first, learn after: on a frame the learner stores the transition, chooses and publishes
    the next action, and only then runs the step's updates, so they overlap the simulator's next
    step and the two network hops. The action is then chosen with the weights (Q-table) and
    epsilon from before that transition's update: one update of staleness in acting, as Ape-X
    style actors have. False (the default) is the paper's order: learn, then act."""
    boundaries: str = "announced"
    """What drives the agent's sub-task hooks (the epsilon reset, the method's
    ``on_subtask_start`` / ``on_subtask_end``, its memory partitions): "announced" (the frames'
    sub-task fields, as the paper), "detected" (``detector`` on the learner's own stream of
    rewards, losses and images; the task index counts its detections) or "none" (the hooks run
    once, for task 0, at the start). The "subtask_end" snapshots the evaluator scores are taken
    at the true sub-task ends in every mode (docs/METHODS.md, "Task-free boundaries")."""
    recognise: bool = False
    """With ``boundaries = "detected"`` and a two-window detector ("ks-image", "wasserstein"):
    once the reference window after a detection is full, compare it with each earlier task's
    reference by the detector's own test, and call a match a return to that task (the agent's
    ``on_subtask_revisit``: a memory per task folds the new task's partition into the earlier
    one). False (the default): every detection starts a new task."""
    detector: str = "page-hinkley"
    """With ``boundaries = "detected"``: the shift detector, a key of
    ``detectors.DETECTORS``: "page-hinkley", "ks-image" or "wasserstein". Its own settings are
    flat keys beside these fields (``ph_*``, ``ks_*``, ``wd_*``)."""
    method_settings: dict[str, Any] = dataclasses.field(default_factory=dict)
    """The settings ``method``'s strategy declares in its ``settings`` dataclass (e.g. EWC's
    ``ewc_lambda``), by name; one absent takes its default. They are flat keys beside the fields
    above in a mapping, TOML and :meth:`to_dict`; :meth:`from_mapping` fills in every default, so
    that a config built by it lists them all."""
    detector_settings: dict[str, Any] = dataclasses.field(default_factory=dict)
    """The settings ``detector`` declares in its ``settings`` dataclass (e.g. Page-Hinkley's
    ``ph_threshold``), by name, held and listed as :attr:`method_settings` are; empty unless
    ``boundaries`` is "detected"."""

    @classmethod
    def from_mapping(
        cls, data: Mapping[str, Any], base: LearnerConfig | None = None
    ) -> LearnerConfig:
        """A validated config from a mapping, over ``base`` (default: the class defaults).

        :param data: field -> value; unknown keys are refused.
        :param base: config whose values fill the fields ``data`` does not set.
        :raises ConfigError: naming the unknown or invalid field.
        """
        if not isinstance(data, Mapping):
            raise ConfigError.of_field("learner", f"expected a mapping, got {type(data).__name__}")
        known = _field_types()
        start = base or cls()
        values = {k: v for k, v in start.to_dict().items() if k in known}
        others: dict[str, Any] = {}
        for key, value in data.items():
            if key in known:
                values[key] = _coerce(key, known[key], value)
            else:
                others[str(key)] = value
        detector_keys, others = _split_detector_settings(
            values["boundaries"], values["detector"], others
        )
        values["detector_settings"] = _detector_settings(
            values["boundaries"], values["detector"], detector_keys, start
        )
        values["method_settings"] = _method_settings(
            values["algorithm"], values["method"], others, start.method_settings
        )
        config = cls(**values)
        config.validate()
        return config

    def to_dict(self) -> dict[str, Any]:
        """The config as a plain flat dict (JSON-able): the fields, then the method's settings."""
        values = dataclasses.asdict(self)
        settings = values.pop("method_settings")
        detector = values.pop("detector_settings")
        return {**values, **detector, **settings}

    def replace(self, **changes: Any) -> LearnerConfig:
        """A validated copy with ``changes`` applied (same checks as :meth:`from_mapping`)."""
        return LearnerConfig.from_mapping(changes, base=self)

    def validate(self) -> None:
        """Check every field.

        :raises ConfigError: naming the first invalid field.
        """
        _choice("algorithm", self.algorithm, AGENTS)
        _choice("qtable_update", self.qtable_update, QTABLE_UPDATES)
        _choice("speedy_alpha", self.speedy_alpha, SPEEDY_ALPHAS)
        _choice("epsilon_schedule", self.epsilon_schedule, SCHEDULES)
        for name in ("lr", "gamma", "epsilon_min", "epsilon_decay", "huber_delta"):
            check_number(name, getattr(self, name))
        if self.lr <= 0:
            raise ConfigError.of_field("lr", f"must be > 0, got {self.lr}")
        if not 0 <= self.gamma < 1:
            raise ConfigError.of_field("gamma", f"must be in [0, 1), got {self.gamma}")
        if not 0 <= self.epsilon_min <= 1:
            raise ConfigError.of_field("epsilon_min", f"must be in [0, 1], got {self.epsilon_min}")
        if not 0 <= self.epsilon_decay < 1:
            raise ConfigError.of_field(
                "epsilon_decay", f"must be in [0, 1), got {self.epsilon_decay}"
            )
        if self.huber_delta <= 0:
            raise ConfigError.of_field("huber_delta", f"must be > 0, got {self.huber_delta}")
        for name, (low, high) in INT_RANGES.items():
            check_int(name, getattr(self, name), low, high)
        _choice("boundaries", self.boundaries, BOUNDARIES)
        _choice("detector", self.detector, _detectors())
        detector = _detectors()[self.detector]
        if self.detector_settings and self.boundaries != "detected":
            raise ConfigError.of_field(
                next(iter(self.detector_settings)),
                "a detector setting, used only with boundaries = 'detected'",
            )
        for key in self.detector_settings:
            if key not in _declared(detector.settings):
                raise ConfigError.of_field(key, f"not a setting of detector {self.detector!r}")
        detector.check_config(self.detector_settings)
        if not isinstance(self.recognise, bool):
            raise ConfigError.of_field(
                "recognise", f"must be true or false, got {self.recognise!r}"
            )
        if self.recognise and self.boundaries != "detected":
            raise ConfigError.of_field("recognise", "used only with boundaries = 'detected'")
        if self.recognise and not _recognises(detector):
            raise ConfigError.of_field(
                "recognise",
                f"detector {self.detector!r} keeps no reference window to recognise a task by; "
                "use ks-image or wasserstein",
            )
        if not isinstance(self.act_first, bool):
            raise ConfigError.of_field(
                "act_first", f"must be true or false, got {self.act_first!r}"
            )
        if self.algorithm == "qtable" and self.lr > 1:
            raise ConfigError.of_field(
                "lr", f"a Q-table step size must be in (0, 1], got {self.lr}"
            )
        if not AGENTS[self.algorithm].strategies:
            if self.method != "none":
                raise ConfigError.of_field(
                    "method", "Q-tables learn from the current transition only: use 'none'"
                )
            if self.method_settings:
                raise ConfigError.of_field(
                    next(iter(self.method_settings)), "unknown learner field"
                )
            return
        strategies = _strategies()
        _choice("method", self.method, strategies)
        strategy = strategies[self.method]
        declared = [] if strategy.settings is None else [f.name for f in fields(strategy.settings)]
        for key in self.method_settings:
            if key not in declared:
                raise ConfigError.of_field(key, f"not a setting of method {self.method!r}")
        strategy.check_config(self)


def _strategies() -> Mapping[str, type[Strategy]]:
    """The method registry, imported when first needed: it pulls in torch, which Q-table
    configs (and importing this module) must not pay for."""
    from services.learner.strategies import STRATEGIES

    return STRATEGIES


def _detectors() -> Mapping[str, type[Detector]]:
    """The detector registry (numpy only: cheap to import)."""
    from services.learner.detectors import DETECTORS

    return DETECTORS


def _recognises(detector: type[Detector]) -> bool:
    """Whether ``detector`` keeps a reference window to recognise a task by."""
    from services.learner.detectors.windows import TwoWindowDetector

    return issubclass(detector, TwoWindowDetector)


def _declared(settings: type[Any] | None) -> list[str]:
    """The field names of a settings dataclass (none for None)."""
    return [] if settings is None else [f.name for f in fields(settings)]


def _field_types() -> dict[str, Any]:
    """Field name -> annotation of the fields a mapping sets directly."""
    nested = ("method_settings", "detector_settings")
    return {f.name: f.type for f in fields(LearnerConfig) if f.name not in nested}


def _split_detector_settings(
    boundaries: Any, detector: Any, given: Mapping[str, Any]
) -> tuple[dict[str, Any], dict[str, Any]]:
    """``given`` split into the keys of ``detector``'s settings and the rest (the method's).

    :raises ConfigError: for a key another detector declares, or any detector's key when
        nothing is detected, naming it.
    """
    detectors = _detectors()
    mine = _declared(detectors[detector].settings) if detector in detectors else []
    owners = {key: name for name, d in detectors.items() for key in _declared(d.settings)}
    ours: dict[str, Any] = {}
    rest: dict[str, Any] = {}
    for key, value in given.items():
        if key in owners and boundaries != "detected":
            raise ConfigError.of_field(
                key,
                f"a setting of detector {owners[key]!r}, used only with boundaries = "
                f"'detected' (boundaries is {boundaries!r})",
            )
        if key in mine:
            ours[key] = value
        elif key in owners:
            raise ConfigError.of_field(
                key, f"a setting of detector {owners[key]!r}, not of {detector!r}"
            )
        else:
            rest[key] = value
    return ours, rest


def _detector_settings(
    boundaries: Any, detector: Any, given: Mapping[str, Any], base: LearnerConfig
) -> dict[str, Any]:
    """The settings of ``detector`` when boundaries are detected (else none, so that the
    announced runs' configs list what they did before): each from ``given``, else ``base`` (when
    it names the same detector), else its default."""
    detectors = _detectors()
    if boundaries != "detected" or detector not in detectors:
        return {}  # (validate() names an unknown detector)
    inherited = base.detector_settings if base.detector == detector else {}
    out: dict[str, Any] = {}
    settings = detectors[detector].settings
    for f in fields(settings) if settings is not None else ():
        if f.name in given:
            out[f.name] = _coerce(f.name, f.type, given[f.name])
        elif f.name in inherited:
            out[f.name] = inherited[f.name]
        else:
            out[f.name] = f.default
    return out


def _method_settings(
    algorithm: str, method: str, given: Mapping[str, Any], base: Mapping[str, Any]
) -> dict[str, Any]:
    """The settings of ``method``: each from ``given``, else ``base``, else its default.

    :raises ConfigError: for a key of ``given`` that is neither a field nor a setting of
        ``method`` (naming what is known).
    """
    declared: dict[str, dataclasses.Field[Any]] = {}
    owners: dict[str, str] = {}  # setting -> the method declaring it, for the message
    spec = AGENTS.get(algorithm)
    if spec is not None and spec.strategies:
        for name, strategy in _strategies().items():
            for f in fields(strategy.settings) if strategy.settings is not None else ():
                owners.setdefault(f.name, name)
                if name == method:
                    declared[f.name] = f
    for key in given:
        if key in declared:
            continue
        if key in owners:
            raise ConfigError.of_field(
                key, f"a setting of method {owners[key]!r}, not of {method!r}"
            )
        known = ", ".join([*_field_types(), *declared])
        raise ConfigError.of_field(key, f"unknown learner field; known: {known}")
    out: dict[str, Any] = {}
    for name, f in declared.items():
        if name in given:
            out[name] = _coerce(name, f.type, given[name])
        elif name in base:
            out[name] = base[name]
        else:
            out[name] = f.default
    return out


def _choice(name: str, value: Any, allowed: Collection[str]) -> None:
    if value not in allowed:
        raise ConfigError.of_field(
            name, f"unknown value {value!r}; expected one of {', '.join(allowed)}"
        )


def _coerce(name: str, annotation: Any, value: Any) -> Any:
    """Accept ints for float fields (TOML/JSON write 1 for 1.0); refuse other type mismatches."""
    if str(annotation) == "bool":
        if not isinstance(value, bool):
            raise ConfigError.of_field(
                name, f"expected true or false, got {type(value).__name__} {value!r}"
            )
        return value
    kind = {"float": float, "int": int, "str": str}.get(str(annotation))
    if kind is float and isinstance(value, int) and not isinstance(value, bool):
        return float(value)
    if kind is not None and (not isinstance(value, kind) or isinstance(value, bool)):
        raise ConfigError.of_field(
            name, f"expected {kind.__name__}, got {type(value).__name__} {value!r}"
        )
    return value
