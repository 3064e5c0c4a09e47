"""The typed, versioned messages of the wire contract.

Each message is a frozen dataclass with class constants ``SCHEMA`` (its name on the wire),
``VERSION`` (the layout version, see docs/PROTOCOL.md "Versioning") and ``MAX_BYTES`` (the size
limit of its encoded form, checked before any parsing). Construction validates every field, so an
invalid message can neither be built nor decoded: a violation raises
`ProtocolError("bad_field:<name>")`, or ``"not_finite:<name>"`` for NaN/inf.

Float fields accept ints (another language may write ``0`` for ``0.0``) and store floats; int
fields refuse floats and bools; ints must fit in an int64 so that other languages can hold them.
Fields typed ``dict`` hold JSON values only (str keys; None, bool, int, finite float, str, list,
dict; nesting depth <= 16).
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass
from typing import Any, ClassVar, Final, Literal

import numpy as np
import numpy.typing as npt

from protocol.actions import ACTIONS, N_ACTIONS
from protocol.errors import ProtocolError
from protocol.keys import is_valid_id

IMAGE_SHAPE: Final[tuple[int, int, int]] = (5, 100, 3)
"""Camera image shape: 5 rows x 100 columns x RGB (the paper, Methods, "State Space")."""

IMAGE_WIDTH: Final[int] = IMAGE_SHAPE[1]
"""W: deviation d lies in [0, W] (the paper's Eq. "reward")."""

REWARD_MIN: Final[float] = -1.0
"""Lowest reward: line lost (terminal) or action 1 / no movement (the paper, Methods, "Reward")."""

REWARD_MAX: Final[float] = 0.5
"""Highest reward: the line's left edge exactly at W/2."""

WHEEL_TOLERANCE: Final[float] = 1e-9
"""How far a command's wheel speeds may be from ``ACTIONS[action]`` (float round trips)."""

INT64_MAX: Final[int] = 2**63 - 1
_INT64_MIN: Final[int] = -(2**63)
_JSON_MAX_DEPTH: Final[int] = 16

SubtaskKind = Literal["start", "end", "schedule_done"]
ControlOp = Literal["open", "close", "replay"]
AnnounceReason = Literal["initial", "subtask_end", "periodic", "final"]

SUBTASK_KINDS: Final[frozenset[str]] = frozenset({"start", "end", "schedule_done"})
CONTROL_OPS: Final[frozenset[str]] = frozenset({"open", "close", "replay"})
ANNOUNCE_REASONS: Final[frozenset[str]] = frozenset({"initial", "subtask_end", "periodic", "final"})

UInt8Array = npt.NDArray[np.uint8]


# --- field validators: each returns the (normalised) value or raises ProtocolError ------------
def _bad(name: str, detail: str) -> ProtocolError:
    return ProtocolError(f"bad_field:{name}", detail)


def _int(name: str, value: object, lo: int = 0, hi: int = INT64_MAX) -> int:
    if type(value) is not int:  # bool is an int subclass: refused on purpose
        raise _bad(name, f"expected int, got {type(value).__name__}")
    if not lo <= value <= hi:
        raise _bad(name, f"{value} not in [{lo}, {hi}]")
    return value


def _float(name: str, value: object, lo: float = -math.inf, hi: float = math.inf) -> float:
    if type(value) is float:
        x = value
    elif type(value) is int:
        try:
            x = float(value)
        except OverflowError:  # an int beyond float range, e.g. 10**400 in JSON
            raise ProtocolError(f"not_finite:{name}", "int beyond float range") from None
    elif isinstance(value, (float, np.floating)):  # np.float64 and friends from producers
        x = float(value)
    else:
        raise _bad(name, f"expected float, got {type(value).__name__}")
    if not math.isfinite(x):
        raise ProtocolError(f"not_finite:{name}", repr(x))
    if not lo <= x <= hi:
        raise _bad(name, f"{x} not in [{lo}, {hi}]")
    return x


def _opt_float(
    name: str, value: object, lo: float = -math.inf, hi: float = math.inf
) -> float | None:
    return None if value is None else _float(name, value, lo, hi)


def _bool(name: str, value: object) -> bool:
    if type(value) is not bool:
        raise _bad(name, f"expected bool, got {type(value).__name__}")
    return value


def _str(name: str, value: object, nonempty: bool = False) -> str:
    if type(value) is not str:
        raise _bad(name, f"expected str, got {type(value).__name__}")
    if nonempty and not value:
        raise _bad(name, "must not be empty")
    return value


def _id(name: str, value: object) -> str:
    if not is_valid_id(value):
        raise _bad(name, "must match [A-Za-z0-9_-]{1,64}")
    assert isinstance(value, str)
    return value


def _choice(name: str, value: object, options: frozenset[str]) -> str:
    if type(value) is not str or value not in options:
        raise _bad(name, f"expected one of {sorted(options)}")
    return value


def _json_value(name: str, value: object, depth: int) -> None:
    if depth > _JSON_MAX_DEPTH:
        raise _bad(name, f"nested deeper than {_JSON_MAX_DEPTH}")
    if value is None or type(value) in (bool, str):
        return
    if type(value) is int:
        if not _INT64_MIN <= value <= INT64_MAX:
            raise _bad(name, "int does not fit in an int64")
        return
    if type(value) is float:
        if not math.isfinite(value):
            raise ProtocolError(f"not_finite:{name}", repr(value))
        return
    if type(value) is list:
        for item in value:
            _json_value(name, item, depth + 1)
        return
    if type(value) is dict:
        for key, item in value.items():
            if type(key) is not str:
                raise _bad(name, "object keys must be str")
            _json_value(name, item, depth + 1)
        return
    raise _bad(name, f"not a JSON value: {type(value).__name__}")


def _json_obj(name: str, value: object) -> dict[str, Any]:
    if type(value) is not dict:
        raise _bad(name, f"expected a JSON object, got {type(value).__name__}")
    _json_value(name, value, 0)
    return value


def _float_list(name: str, value: object) -> list[float]:
    if type(value) not in (list, tuple):
        raise _bad(name, f"expected a list of floats, got {type(value).__name__}")
    return [_float(name, x) for x in value]  # type: ignore[attr-defined]


def _set(obj: object, name: str, value: object) -> None:
    """Store a normalised value in a frozen dataclass (only from __post_init__)."""
    object.__setattr__(obj, name, value)


class Message:
    """Base of every wire message: the class constants the codec needs."""

    SCHEMA: ClassVar[str]
    """The message's name on the wire, e.g. ``"trackshift.frame"``."""
    VERSION: ClassVar[int]
    """Layout version; decoders reject other versions (docs/PROTOCOL.md, "Versioning")."""
    MAX_BYTES: ClassVar[int]
    """Largest accepted encoded size in bytes; larger payloads are refused before parsing."""
    BLOBS: ClassVar[dict[str, tuple[int, ...] | None]] = {}
    """Fields carried as raw uint8 bytes after the header: name -> exact shape, or None for a
    1-D blob of any length decoded to ``bytes``."""
    OPTIONAL: ClassVar[frozenset[str]] = frozenset()
    """Header fields added to this version later (docs/PROTOCOL.md, "Versioning"): a sender
    always writes them, a reader takes an absent one as its default (null), so senders from
    before the field still decode."""


@dataclass(frozen=True, eq=False)
class Frame(Message):
    """One camera frame of an env and the outcome of the action that led to it.

    Sent by the simulator on ``sim/<env>/frame``. The learner (or evaluator) answers every frame
    that is neither terminated nor truncated with a `Command` naming its ``seq``.

    :param env: env id.
    :param seq: frame number in this env, starting at 0, +1 per new frame; a re-sent frame keeps
        its seq (receivers de-duplicate by it).
    :param step: actions executed in this env so far.
    :param subtask: index of the current sub-task (0-based).
    :param episode: episode index in this env (0-based).
    :param episode_step: actions executed in this episode so far.
    :param image: uint8 array of shape (5, 100, 3), RGB; stored read-only.
    :param reward: reward of the action that led to this frame, in [-1, 0.5]; 0.0 on a first frame.
    :param terminated: the line was lost (terminal state); the next frame is a reset (first) frame.
    :param truncated: the episode was cut (end of an open track, end of a sub-task); not terminal.
    :param first: first frame of an episode (after a reset); never terminated nor truncated.
    :param subtask_end: last frame of a sub-task; always final (``truncated``, or ``terminated``
        when the last action lost the line).
    :param deviation: the line's left edge column in [0, 100] (sub-pixel), None when not found.
    :param pose: ground-truth (x m, y m, heading rad) of the robot, for logging only.
    :param progress: distance along the track's centre line in m.
    :param sim_time: simulated seconds since the env opened, >= 0.
    :param applied_action: the action (0..8) the simulator applied in the step that produced
        this frame, which in realtime mode may be a held one rather than the one commanded;
        None on a first frame and wherever it is not known (optional on the wire: a frame
        from a sender that predates the field decodes with None).
    """

    SCHEMA: ClassVar[str] = "trackshift.frame"
    VERSION: ClassVar[int] = 1
    MAX_BYTES: ClassVar[int] = 8 * 1024
    BLOBS: ClassVar[dict[str, tuple[int, ...] | None]] = {"image": IMAGE_SHAPE}
    OPTIONAL: ClassVar[frozenset[str]] = frozenset({"applied_action"})

    env: str
    seq: int
    step: int
    subtask: int
    episode: int
    episode_step: int
    image: UInt8Array
    reward: float
    terminated: bool
    truncated: bool
    first: bool
    subtask_end: bool
    deviation: float | None
    pose: tuple[float, float, float]
    progress: float
    sim_time: float
    applied_action: int | None = None

    def __post_init__(self) -> None:
        _id("env", self.env)
        _int("seq", self.seq)
        _int("step", self.step)
        _int("subtask", self.subtask)
        _int("episode", self.episode)
        _int("episode_step", self.episode_step)
        image = self.image
        if not isinstance(image, np.ndarray):
            raise _bad("image", f"expected numpy array, got {type(image).__name__}")
        if image.dtype != np.uint8:
            raise _bad("image", f"expected dtype uint8, got {image.dtype}")
        if image.shape != IMAGE_SHAPE:
            raise _bad("image", f"expected shape {IMAGE_SHAPE}, got {image.shape}")
        if image.flags.writeable:  # frozen means frozen: keep a read-only private copy
            image = image.copy()
            image.flags.writeable = False
            _set(self, "image", image)
        reward = _float("reward", self.reward, REWARD_MIN, REWARD_MAX)
        if reward != self.reward or type(self.reward) is not float:
            _set(self, "reward", reward)
        _bool("terminated", self.terminated)
        _bool("truncated", self.truncated)
        _bool("first", self.first)
        _bool("subtask_end", self.subtask_end)
        if self.first and reward != 0.0:
            raise _bad("reward", "a first frame carries reward 0.0")
        if self.first and (self.terminated or self.truncated):
            raise _bad("first", "a first frame is neither terminated nor truncated")
        if self.subtask_end and not (self.terminated or self.truncated):
            raise _bad("subtask_end", "the last frame of a sub-task is terminated or truncated")
        if self.deviation is not None:
            _set(self, "deviation", _float("deviation", self.deviation, 0.0, float(IMAGE_WIDTH)))
        pose = self.pose
        if type(pose) not in (tuple, list) or len(pose) != 3:
            raise _bad("pose", "expected 3 floats (x, y, heading)")
        _set(
            self,
            "pose",
            (_float("pose", pose[0]), _float("pose", pose[1]), _float("pose", pose[2])),
        )
        _set(self, "progress", _float("progress", self.progress))
        _set(self, "sim_time", _float("sim_time", self.sim_time, 0.0))
        if self.applied_action is not None:
            _int("applied_action", self.applied_action, 0, N_ACTIONS - 1)
            if self.first:
                raise _bad("applied_action", "a first frame follows a reset, not an action")

    @property
    def final(self) -> bool:
        """Whether the episode ends here (terminated or truncated): such a frame is not answered."""
        return self.terminated or self.truncated

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, Frame):
            return NotImplemented
        names = [n for n in self.__dataclass_fields__ if n != "image"]
        return all(getattr(self, n) == getattr(other, n) for n in names) and bool(
            np.array_equal(self.image, other.image)
        )

    __hash__ = None  # type: ignore[assignment]


@dataclass(frozen=True)
class Command(Message):
    """The action chosen for one frame, sent on ``sim/<env>/cmd``.

    :param env: env id (must match the key's env).
    :param frame_seq: the ``seq`` of the frame this command answers.
    :param action: action index in 0..8 (paper's action + 1).
    :param left: left wheel speed in m/s; must equal ``ACTIONS[action][0]`` within 1e-9.
    :param right: right wheel speed in m/s; must equal ``ACTIONS[action][1]`` within 1e-9.
    :param policy_version: version of the policy that chose the action.
    """

    SCHEMA: ClassVar[str] = "trackshift.command"
    VERSION: ClassVar[int] = 1
    MAX_BYTES: ClassVar[int] = 2 * 1024

    env: str
    frame_seq: int
    action: int
    left: float
    right: float
    policy_version: int

    def __post_init__(self) -> None:
        _id("env", self.env)
        _int("frame_seq", self.frame_seq)
        action = _int("action", self.action, 0, N_ACTIONS - 1)
        left = _float("left", self.left)
        right = _float("right", self.right)
        want_left, want_right = ACTIONS[action]
        if abs(left - want_left) > WHEEL_TOLERANCE:
            raise _bad("left", f"action {action} drives the left wheel at {want_left} m/s")
        if abs(right - want_right) > WHEEL_TOLERANCE:
            raise _bad("right", f"action {action} drives the right wheel at {want_right} m/s")
        _set(self, "left", left)
        _set(self, "right", right)
        _int("policy_version", self.policy_version)

    @classmethod
    def of(cls, env: str, frame_seq: int, action: int, policy_version: int) -> Command:
        """A command with the wheel speeds taken from ``ACTIONS[action]``.

        :param env: env id.
        :param frame_seq: seq of the answered frame.
        :param action: action index 0..8.
        :param policy_version: version of the acting policy.
        """
        if type(action) is not int or not 0 <= action < N_ACTIONS:
            raise _bad("action", f"expected int in 0..{N_ACTIONS - 1}")
        left, right = ACTIONS[action]
        return cls(env, frame_seq, action, left, right, policy_version)


@dataclass(frozen=True)
class SubtaskEvent(Message):
    """A sub-task boundary in an env's schedule, sent on ``sim/<env>/subtask``.

    :param env: env id.
    :param kind: ``"start"`` (sub-task begins), ``"end"`` (its last frame was sent) or
        ``"schedule_done"`` (no sub-task follows).
    :param index: sub-task index (0-based); ``schedule_done`` carries the last sub-task's index,
        track, steps and overrides.
    :param track: the sub-task's track name.
    :param steps: the sub-task's length in training steps.
    :param overrides: world overrides of the sub-task (JSON object).
    :param at_step: the env's ``step`` counter when the event happened.
    :param count: number of sub-tasks in the schedule.
    """

    SCHEMA: ClassVar[str] = "trackshift.subtask_event"
    VERSION: ClassVar[int] = 1
    MAX_BYTES: ClassVar[int] = 64 * 1024

    env: str
    kind: SubtaskKind
    index: int
    track: str
    steps: int
    overrides: dict[str, Any]
    at_step: int
    count: int

    def __post_init__(self) -> None:
        _id("env", self.env)
        _choice("kind", self.kind, SUBTASK_KINDS)
        _int("index", self.index)
        _str("track", self.track)
        _int("steps", self.steps)
        _json_obj("overrides", self.overrides)
        _int("at_step", self.at_step)
        _int("count", self.count)


@dataclass(frozen=True)
class EnvControl(Message):
    """A request to the simulator's ``sim/control`` queryable: open, close or replay an env.

    ``replay`` asks the simulator to publish again, in order, the frames and sub-task events of
    ``env`` from frame ``from_seq`` on (those it still holds): a restarted learner or evaluator
    catches up from its last checkpoint this way, and receivers de-duplicate by ``seq``.

    :param op: ``"open"``, ``"close"`` or ``"replay"``.
    :param env: env id to open, close or replay (e.g. ``"eval-2"``, ``"train"``).
    :param track: track name (or path) for ``open``; ignored otherwise.
    :param overrides: world overrides for ``open`` (JSON object).
    :param seed: the env's seed, an int in [0, 2**63 - 1].
    :param from_seq: ``replay``: the first frame wanted; 0 otherwise.
    """

    SCHEMA: ClassVar[str] = "trackshift.env_control"
    VERSION: ClassVar[int] = 2
    MAX_BYTES: ClassVar[int] = 64 * 1024

    op: ControlOp
    env: str
    track: str
    overrides: dict[str, Any]
    seed: int
    from_seq: int = 0

    def __post_init__(self) -> None:
        _choice("op", self.op, CONTROL_OPS)
        _id("env", self.env)
        _str("track", self.track)
        _json_obj("overrides", self.overrides)
        _int("seed", self.seed)
        _int("from_seq", self.from_seq)


@dataclass(frozen=True)
class EnvControlReply(Message):
    """The simulator's reply to an `EnvControl` request.

    :param env: env id of the request.
    :param ok: whether the request was carried out.
    :param error: why not ("" when ok).
    """

    SCHEMA: ClassVar[str] = "trackshift.env_control_reply"
    VERSION: ClassVar[int] = 1
    MAX_BYTES: ClassVar[int] = 16 * 1024

    env: str
    ok: bool
    error: str

    def __post_init__(self) -> None:
        _id("env", self.env)
        _bool("ok", self.ok)
        _str("error", self.error)


@dataclass(frozen=True)
class PolicyAnnounce(Message):
    """A new frozen policy exists, sent on ``learner/policy/announce``; fetch it with a get on
    ``learner/snapshot/<version>``.

    :param version: policy version (>= 0, increasing).
    :param kind: agent kind, e.g. ``"qtable"`` or ``"dqn"``.
    :param step: learner training step at the snapshot.
    :param subtask: the sub-task it was frozen after (>= 0), or -1 for none.
    :param reason: ``"initial"``, ``"subtask_end"``, ``"periodic"`` or ``"final"``.
    """

    SCHEMA: ClassVar[str] = "trackshift.policy_announce"
    VERSION: ClassVar[int] = 1
    MAX_BYTES: ClassVar[int] = 2 * 1024

    version: int
    kind: str
    step: int
    subtask: int
    reason: AnnounceReason

    def __post_init__(self) -> None:
        _int("version", self.version)
        _str("kind", self.kind, nonempty=True)
        _int("step", self.step)
        _int("subtask", self.subtask, -1)
        _choice("reason", self.reason, ANNOUNCE_REASONS)


@dataclass(frozen=True)
class PolicySnapshot(Message):
    """A frozen policy, the reply to a get on ``learner/snapshot/<version>``.

    :param version: policy version.
    :param kind: agent kind (selects how ``weights`` are read).
    :param step: learner training step at the snapshot.
    :param subtask: the sub-task it was frozen after, or -1.
    :param reason: as in `PolicyAnnounce`.
    :param metadata: what the policy needs besides weights (JSON object: state bins, ...).
    :param weights: the serialised parameters (opaque bytes, format owned by the learner).
    """

    SCHEMA: ClassVar[str] = "trackshift.policy_snapshot"
    VERSION: ClassVar[int] = 1
    MAX_BYTES: ClassVar[int] = 16 * 1024 * 1024
    BLOBS: ClassVar[dict[str, tuple[int, ...] | None]] = {"weights": None}

    version: int
    kind: str
    step: int
    subtask: int
    reason: AnnounceReason
    metadata: dict[str, Any]
    weights: bytes

    def __post_init__(self) -> None:
        _int("version", self.version)
        _str("kind", self.kind, nonempty=True)
        _int("step", self.step)
        _int("subtask", self.subtask, -1)
        _choice("reason", self.reason, ANNOUNCE_REASONS)
        _json_obj("metadata", self.metadata)
        if isinstance(self.weights, (bytearray, memoryview)):
            _set(self, "weights", bytes(self.weights))
        elif type(self.weights) is not bytes:
            raise _bad("weights", f"expected bytes, got {type(self.weights).__name__}")


@dataclass(frozen=True)
class LearnerStats(Message):
    """Periodic learner statistics, sent on ``learner/stats``.

    :param step: training steps so far.
    :param subtask: current sub-task index, or -1 before the first.
    :param episode: episodes so far.
    :param epsilon: current exploration rate in [0, 1].
    :param loss: recent mean loss, None when no update happened yet.
    :param steps_per_s: recent training speed, >= 0.
    :param updates: gradient/table updates so far.
    :param recent_returns: returns of the latest finished episodes.
    :param rejected: rejected messages so far, per reason.
    :param detections: with ``boundaries = "detected"``, the steps at which the learner detected
        a sub-task shift (the latest 1,000, increasing), else empty; None from a sender that
        predates the field (optional on the wire).
    :param revisits: with ``recognise = true``, each return to an earlier task the learner
        recognised as ``[step, task, earlier task]`` (the latest 1,000, steps increasing,
        earlier < task); None from a learner that does not recognise tasks (optional).
    """

    SCHEMA: ClassVar[str] = "trackshift.learner_stats"
    VERSION: ClassVar[int] = 1
    MAX_BYTES: ClassVar[int] = 256 * 1024
    OPTIONAL: ClassVar[frozenset[str]] = frozenset({"detections", "revisits"})

    step: int
    subtask: int
    episode: int
    epsilon: float
    loss: float | None
    steps_per_s: float
    updates: int
    recent_returns: list[float]
    rejected: dict[str, int]
    detections: list[int] | None = None
    revisits: list[list[int]] | None = None

    def __post_init__(self) -> None:
        _int("step", self.step)
        _int("subtask", self.subtask, -1)
        _int("episode", self.episode)
        _set(self, "epsilon", _float("epsilon", self.epsilon, 0.0, 1.0))
        _set(self, "loss", _opt_float("loss", self.loss))
        _set(self, "steps_per_s", _float("steps_per_s", self.steps_per_s, 0.0))
        _int("updates", self.updates)
        _set(self, "recent_returns", _float_list("recent_returns", self.recent_returns))
        if type(self.rejected) is not dict:
            raise _bad("rejected", "expected an object of str -> int")
        for key, count in self.rejected.items():
            if type(key) is not str:
                raise _bad("rejected", "keys must be str")
            _int("rejected", count)
        if self.detections is not None:
            if type(self.detections) is not list or len(self.detections) > 1000:
                raise _bad("detections", "expected a list of at most 1000 steps")
            for step in self.detections:
                _int("detections", step)
            if any(a >= b for a, b in itertools.pairwise(self.detections)):
                raise _bad("detections", "steps must increase")
        if self.revisits is not None:
            if type(self.revisits) is not list or len(self.revisits) > 1000:
                raise _bad("revisits", "expected a list of at most 1000 [step, task, earlier]")
            for item in self.revisits:
                if type(item) is not list or len(item) != 3:
                    raise _bad("revisits", "expected [step, task, earlier] triples")
                for value in item:
                    _int("revisits", value)
                if item[2] >= item[1]:
                    raise _bad("revisits", "the earlier task must precede the task")
            if any(a[0] >= b[0] for a, b in itertools.pairwise(self.revisits)):
                raise _bad("revisits", "steps must increase")


@dataclass(frozen=True)
class EvalResult(Message):
    """One frozen policy's evaluation, sent on ``evaluator/result/<subtask>``.

    :param subtask: the sub-task the policy was frozen after.
    :param policy_version: the evaluated policy's version.
    :param setting: what it was evaluated on: a JSON object with at least ``"track"`` (str),
        usually also ``"overrides"``.
    :param eval_steps: evaluation steps run.
    :param sum_reward: sum of all rewards over the evaluation.
    :param episodes: finished episodes.
    :param mean_episode_return: mean sum of rewards of an episode.
    :param reward_per_step: ``sum_reward / eval_steps``.
    :param action_counts: how often each of the 9 actions was chosen.
    """

    SCHEMA: ClassVar[str] = "trackshift.eval_result"
    VERSION: ClassVar[int] = 1
    MAX_BYTES: ClassVar[int] = 64 * 1024

    subtask: int
    policy_version: int
    setting: dict[str, Any]
    eval_steps: int
    sum_reward: float
    episodes: int
    mean_episode_return: float
    reward_per_step: float
    action_counts: list[int]

    def __post_init__(self) -> None:
        _int("subtask", self.subtask)
        _int("policy_version", self.policy_version)
        setting = _json_obj("setting", self.setting)
        if type(setting.get("track")) is not str:
            raise _bad("setting", 'needs a "track" string')
        _int("eval_steps", self.eval_steps)
        _set(self, "sum_reward", _float("sum_reward", self.sum_reward))
        _int("episodes", self.episodes)
        _set(self, "mean_episode_return", _float("mean_episode_return", self.mean_episode_return))
        _set(self, "reward_per_step", _float("reward_per_step", self.reward_per_step))
        counts = self.action_counts
        if type(counts) not in (list, tuple) or len(counts) != N_ACTIONS:
            raise _bad("action_counts", f"expected a list of {N_ACTIONS} ints")
        _set(self, "action_counts", [_int("action_counts", c) for c in counts])


@dataclass(frozen=True)
class RunDone(Message):
    """The run is over, sent on ``evaluator/done``; every service exits on it.

    :param ok: whether the run completed (results.json written).
    :param reason: why it ended (e.g. ``"schedule_done"``, or an error).
    :param results_path: path of results.json ("" if none).
    """

    SCHEMA: ClassVar[str] = "trackshift.run_done"
    VERSION: ClassVar[int] = 1
    MAX_BYTES: ClassVar[int] = 16 * 1024

    ok: bool
    reason: str
    results_path: str

    def __post_init__(self) -> None:
        _bool("ok", self.ok)
        _str("reason", self.reason)
        _str("results_path", self.results_path)


MESSAGE_TYPES: Final[tuple[type[Message], ...]] = (
    Frame,
    Command,
    SubtaskEvent,
    EnvControl,
    EnvControlReply,
    PolicyAnnounce,
    PolicySnapshot,
    LearnerStats,
    EvalResult,
    RunDone,
)
"""Every message type, in docs/PROTOCOL.md order."""

BY_SCHEMA: Final[dict[str, type[Message]]] = {t.SCHEMA: t for t in MESSAGE_TYPES}
"""Message type by its wire ``SCHEMA`` name."""
