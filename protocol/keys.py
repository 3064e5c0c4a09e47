"""Every Zenoh key expression of a run, built and parsed in one place.

Layout: ``trackshift/<run>/<service>/<channel>[/<variable part>]``. The run id comes second so
that two runs sharing a Zenoh network never see each other's traffic, and variable parts come
last so that one wildcard (``*``) selects a family, e.g. every env's commands
``trackshift/<run>/sim/*/cmd``.

A put on a key that a subscriber's wildcard matches reaches that subscriber whatever the sender
meant, and a put *on a wildcard* (``trackshift/**``) reaches every subscriber at once. So a
receiver must take the concrete key it got apart with a ``parse_*`` method, which validates every
part and raises `ProtocolError("bad_key")`, before trusting the payload.

Run ids, env ids and service names match ``[A-Za-z0-9_-]{1,64}``; numbers (snapshot versions,
sub-task indices) are plain non-negative decimals without leading zeros that fit in an int64.
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from typing import Final

from protocol.errors import ProtocolError

PREFIX: Final[str] = "trackshift"
"""First chunk of every key of the project."""

ID_PATTERN: Final[str] = r"[A-Za-z0-9_-]{1,64}"
"""Allowed run ids, env ids and service names: no ``/``, ``*``, ``$``, ``?``, ``#`` or spaces."""

TRAIN_ENV: Final[str] = "train"
"""Env id of the training env (the first one when a run trains on several)."""

_ID_RE: Final = re.compile(ID_PATTERN)
_NUM_RE: Final = re.compile(r"0|[1-9][0-9]{0,18}")
_INT64_MAX: Final[int] = 2**63 - 1


def is_valid_id(value: object) -> bool:
    """Whether ``value`` is a string matching `ID_PATTERN`.

    :param value: anything; non-strings are not valid ids.
    """
    return isinstance(value, str) and _ID_RE.fullmatch(value) is not None


def check_id(value: object, what: str) -> str:
    """Return ``value`` if it is a valid id, else raise `ValueError` naming ``what``.

    :param value: the candidate id.
    :param what: the name shown in the error, e.g. ``"env id"``.
    """
    if not is_valid_id(value):
        raise ValueError(f"invalid {what} {value!r}: must match {ID_PATTERN}")
    assert isinstance(value, str)
    return value


def train_env_id(index: int) -> str:
    """Env id of training env ``index``: ``train`` for 0 (what a single-env run uses), then
    ``train-1``, ``train-2``, ... for the further instances a learner acts in at once.

    :param index: the instance's index, an int >= 0.
    """
    _check_number(index, "training env index")
    return TRAIN_ENV if index == 0 else f"{TRAIN_ENV}-{index}"


EVAL_ENV_PREFIX: Final[str] = "eval-"
"""Env ids of the evaluator's envs start with it (``eval-r1-c0``, ``eval-v7``)."""


def is_eval_env_id(value: object) -> bool:
    """Whether ``value`` is an evaluation env's id: a valid id starting with ``eval-``, more
    after it. The simulator opens and closes only such envs on request."""
    return (
        is_valid_id(value)
        and isinstance(value, str)
        and value.startswith(EVAL_ENV_PREFIX)
        and len(value) > len(EVAL_ENV_PREFIX)
    )


def simulator_service(shard: int) -> str:
    """Service name (liveliness token, log and stats file) of simulator process ``shard``:
    ``simulator`` for 0 (a one-process run's), then ``simulator-1``, ``simulator-2``, ...

    :param shard: the process's shard, an int >= 0.
    """
    _check_number(shard, "simulator shard")
    return "simulator" if shard == 0 else f"simulator-{shard}"


def _check_number(value: object, what: str) -> int:
    if isinstance(value, bool) or not isinstance(value, int) or not 0 <= value <= _INT64_MAX:
        raise ValueError(f"invalid {what} {value!r}: must be an int in [0, 2**63 - 1]")
    return value


def _parse_number(text: str) -> int:
    if _NUM_RE.fullmatch(text) is None:
        raise ProtocolError("bad_key", f"not a plain non-negative decimal: {text[:80]!r}")
    value = int(text)
    if value > _INT64_MAX:
        raise ProtocolError("bad_key", "number does not fit in an int64")
    return value


@dataclass(frozen=True)
class Keys:
    """Key expressions of one run.

    :param run_id: the run's id, matching `ID_PATTERN`; `ValueError` otherwise.
    """

    run_id: str
    """The run's id; every key starts with ``trackshift/<run_id>/``."""

    def __post_init__(self) -> None:
        check_id(self.run_id, "run id")

    @property
    def root(self) -> str:
        """``trackshift/<run>``: the common prefix of the run's keys."""
        return f"{PREFIX}/{self.run_id}"

    # --- simulator -------------------------------------------------------------------------
    def frame(self, env: str) -> str:
        """``trackshift/<run>/sim/<env>/frame``: frames of one env (simulator -> all).

        :param env: the env id.
        """
        return f"{self.root}/sim/{check_id(env, 'env id')}/frame"

    def cmd(self, env: str) -> str:
        """``trackshift/<run>/sim/<env>/cmd``: commands for one env (driver -> simulator).

        :param env: the env id.
        """
        return f"{self.root}/sim/{check_id(env, 'env id')}/cmd"

    def subtask(self, env: str) -> str:
        """``trackshift/<run>/sim/<env>/subtask``: sub-task events of one env.

        :param env: the env id.
        """
        return f"{self.root}/sim/{check_id(env, 'env id')}/subtask"

    def control(self) -> str:
        """``trackshift/<run>/sim/control``: the simulator's queryable opening/closing envs."""
        return f"{self.root}/sim/control"

    def any_frame(self) -> str:
        """``trackshift/<run>/sim/*/frame``: every env's frames (subscribers only)."""
        return f"{self.root}/sim/*/frame"

    def any_cmd(self) -> str:
        """``trackshift/<run>/sim/*/cmd``: every env's commands (subscribers only)."""
        return f"{self.root}/sim/*/cmd"

    def any_subtask(self) -> str:
        """``trackshift/<run>/sim/*/subtask``: every env's sub-task events (subscribers only)."""
        return f"{self.root}/sim/*/subtask"

    # --- learner ---------------------------------------------------------------------------
    def policy_announce(self) -> str:
        """``trackshift/<run>/learner/policy/announce``: a new snapshot version exists."""
        return f"{self.root}/learner/policy/announce"

    def snapshot(self, version: int) -> str:
        """``trackshift/<run>/learner/snapshot/<version>``: the key to ``get`` one snapshot.

        :param version: the policy version, an int >= 0.
        """
        return f"{self.root}/learner/snapshot/{_check_number(version, 'policy version')}"

    def any_snapshot(self) -> str:
        """``trackshift/<run>/learner/snapshot/*``: the learner's snapshot queryable."""
        return f"{self.root}/learner/snapshot/*"

    def stats(self) -> str:
        """``trackshift/<run>/learner/stats``: periodic learner statistics."""
        return f"{self.root}/learner/stats"

    # --- evaluator -------------------------------------------------------------------------
    def eval_result(self, subtask: int) -> str:
        """``trackshift/<run>/evaluator/result/<subtask>``: one frozen policy's evaluation.

        :param subtask: the sub-task index, an int >= 0.
        """
        return f"{self.root}/evaluator/result/{_check_number(subtask, 'sub-task index')}"

    def any_eval_result(self) -> str:
        """``trackshift/<run>/evaluator/result/*``: every evaluation result (subscribers)."""
        return f"{self.root}/evaluator/result/*"

    def eval_done(self) -> str:
        """``trackshift/<run>/evaluator/done``: the run is over (every service exits)."""
        return f"{self.root}/evaluator/done"

    # --- liveliness ------------------------------------------------------------------------
    def alive(self, service: str) -> str:
        """``trackshift/<run>/alive/<service>``: a service's liveliness token.

        :param service: the service name, e.g. ``"learner"``.
        """
        return f"{self.root}/alive/{check_id(service, 'service name')}"

    def any_alive(self) -> str:
        """``trackshift/<run>/alive/*``: every service's liveliness token."""
        return f"{self.root}/alive/*"

    def everything(self) -> str:
        """``trackshift/<run>/**``: all of the run's traffic (recorders, debugging)."""
        return f"{self.root}/**"

    # --- parsing ---------------------------------------------------------------------------
    def _tail(
        self, key: object, middle: tuple[str, ...], n_vars: int, suffix: tuple[str, ...]
    ) -> list[str]:
        """Check ``key`` is root/middle/<n_vars parts>/suffix; return the variable parts."""
        text = str(key)
        parts = text.split("/")
        head = (PREFIX, self.run_id, *middle)
        if len(parts) != len(head) + n_vars + len(suffix):
            raise ProtocolError("bad_key", f"unexpected shape: {text[:200]!r}")
        if tuple(parts[: len(head)]) != head:
            raise ProtocolError("bad_key", f"not this run's {'/'.join(middle)} key: {text[:200]!r}")
        if suffix and tuple(parts[len(parts) - len(suffix) :]) != suffix:
            raise ProtocolError("bad_key", f"unexpected suffix: {text[:200]!r}")
        return parts[len(head) : len(head) + n_vars]

    def _parse_env(self, key: object, channel: str) -> str:
        (env,) = self._tail(key, ("sim",), 1, (channel,))
        if not is_valid_id(env):
            raise ProtocolError("bad_key", f"invalid env id {env[:80]!r}")
        return env

    def parse_frame(self, key: object) -> str:
        """The env id of a concrete frame key; `ProtocolError("bad_key")` otherwise.

        :param key: the received key (``str`` or ``zenoh.KeyExpr``).
        """
        return self._parse_env(key, "frame")

    def parse_cmd(self, key: object) -> str:
        """The env id of a concrete command key; `ProtocolError("bad_key")` otherwise.

        :param key: the received key (``str`` or ``zenoh.KeyExpr``).
        """
        return self._parse_env(key, "cmd")

    def parse_subtask(self, key: object) -> str:
        """The env id of a concrete sub-task event key; `ProtocolError("bad_key")` otherwise.

        :param key: the received key (``str`` or ``zenoh.KeyExpr``).
        """
        return self._parse_env(key, "subtask")

    def parse_snapshot(self, key: object) -> int:
        """The version in a concrete snapshot key (e.g. a query's key); `ProtocolError` otherwise.

        :param key: the received key (``str`` or ``zenoh.KeyExpr``).
        """
        (number,) = self._tail(key, ("learner", "snapshot"), 1, ())
        return _parse_number(number)

    def parse_eval_result(self, key: object) -> int:
        """The sub-task index in a concrete result key; `ProtocolError("bad_key")` otherwise.

        :param key: the received key (``str`` or ``zenoh.KeyExpr``).
        """
        (number,) = self._tail(key, ("evaluator", "result"), 1, ())
        return _parse_number(number)

    def parse_alive(self, key: object) -> str:
        """The service name of a concrete liveliness key; `ProtocolError("bad_key")` otherwise.

        :param key: the received key (``str`` or ``zenoh.KeyExpr``).
        """
        (service,) = self._tail(key, ("alive",), 1, ())
        if not is_valid_id(service):
            raise ProtocolError("bad_key", f"invalid service name {service[:80]!r}")
        return service

    def check_exact(self, key: object, expected: str) -> None:
        """Raise `ProtocolError("bad_key")` unless ``key`` is exactly ``expected``.

        For fixed keys (control, announce, stats, done): a subscriber on a fixed key also gets
        puts on wildcards that include it, e.g. ``trackshift/<run>/**``.

        :param key: the received key (``str`` or ``zenoh.KeyExpr``).
        :param expected: the key built by this class, e.g. ``keys.eval_done()``.
        """
        if str(key) != expected:
            raise ProtocolError("bad_key", f"expected {expected!r}, got {str(key)[:200]!r}")
