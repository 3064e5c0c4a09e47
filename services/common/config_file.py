"""The experiment file: one TOML (or resolved JSON) document that every service reads its part of.

Layout (docs/CONFIG.md has the full reference)::

    [experiment]        run_id, seed, preset, schedule, train_steps, eval_steps, world, ...
    [world]             overrides on the named world (fidelity knobs, scene, ...)
    [learner]           overrides on the preset's learner config
    [schedules.NAME]    user-defined schedules: subtasks = [{track=..., steps=..., overrides={...}}]

Each service resolves only the part it owns (the simulator the schedule and world, the learner its
config); ``trackshift up`` resolves all parts before any process starts, so a broken file is refused
with the field named.
"""

from __future__ import annotations

import json
import re
import tomllib
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

SECTIONS = ("experiment", "world", "learner", "schedules", "evaluator")

EXPERIMENT_KEYS = (
    "run_id", "preset", "seed", "schedule", "train_steps", "eval_steps", "world", "realtime",
    "resend_after", "checkpoint_every", "train_envs", "sim_processes", "stall_timeout",
)  # fmt: skip
"""The keys of ``[experiment]``; anything else is refused (a typo would otherwise be ignored)."""
EVALUATOR_KEYS = (
    "matrix", "curve_steps", "record", "eval_blocks", "eval_start_offset",
    "eval_start_heading_deg", "curve_window", "tensorboard",
)  # fmt: skip
"""The keys of ``[evaluator]``."""
SCHEDULE_KEYS = ("subtasks",)
"""The keys of a ``[schedules.NAME]`` table (its sub-tasks' own keys: ``schedule.SUBTASK_KEYS``).
``[world]`` and ``[learner]`` are checked by their owners against ``world.FIELDS`` and the fields
of ``LearnerConfig``."""

MAX_SEED = 2**31 - 1
"""Largest ``[experiment].seed`` (every generator the services seed takes it)."""
MAX_STEPS = 10**9
"""Largest step count of any kind (a sub-task's training steps, evaluation steps, checkpoint
period): far above any real run, and below what the int64 message fields could overflow."""
MAX_START_OFFSET = 0.01
"""Largest world ``start_offset`` (and ``[evaluator].eval_start_offset``), metres. The start
pose puts the camera centre on the line's left edge; with the largest heading too, the edge
starts at most 10 mm + 4 cm x sin 30 deg = 30 mm from the image centre, well inside the
footprint's 57 mm half-width: the line is in view at every start (docs/WORLD.md, "World
fidelity")."""
MAX_START_HEADING_DEG = 30.0
"""Largest world ``start_heading_deg`` (and ``[evaluator].eval_start_heading_deg``), degrees:
beyond it the camera, 4 cm ahead of the axle, swings the line towards the image border before
the robot has moved."""


class ConfigError(ValueError):
    """A config file or option is wrong; the message names the file and the field.

    :param message: what is wrong, and where.
    :param field: the offending field's name when the raiser knows it only by name (a field of
        the learner's config, placed in the file by ``services.learner.settings``); else None.
    """

    def __init__(self, message: str, field: str | None = None) -> None:
        super().__init__(message)
        self.field = field

    @classmethod
    def of_field(cls, field: str, problem: str) -> ConfigError:
        """The error of the field named ``field``, its message ``"<field>: <problem>"``.

        :param field: the field's name.
        :param problem: what is wrong with it.
        """
        return cls(f"{field}: {problem}", field)


def load_document(path: str | Path) -> dict[str, Any]:
    """Read an experiment file (``.toml`` written by a user, ``.json`` as resolved by ``up``).

    :param path: the file.
    :raises ConfigError: unreadable file, syntax error, unknown top-level section.
    """
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except OSError as exc:
        raise ConfigError(f"{p}: cannot read config file: {exc.strerror or exc}") from exc
    try:
        doc: Any = json.loads(text) if p.suffix == ".json" else tomllib.loads(text)
    except (tomllib.TOMLDecodeError, json.JSONDecodeError) as exc:
        raise ConfigError(
            f"{p}: not valid {'JSON' if p.suffix == '.json' else 'TOML'}: {exc}"
        ) from exc
    return check_document(doc, str(p))


def check_document(doc: Any, source: str = "") -> dict[str, Any]:
    """Check the shape of an experiment document and the keys of the sections it owns here.

    :param doc: the parsed document.
    :param source: a name for error messages (the file's path; empty: none).
    :raises ConfigError: not a table of tables, an unknown section, or an unknown key of
        ``[experiment]``, ``[evaluator]`` or a ``[schedules.NAME]`` table.
    """
    head = f"{source}: " if source else ""
    if not isinstance(doc, dict):
        raise ConfigError(f"{head}the document must be a table of sections")
    for key, value in doc.items():
        if key not in SECTIONS:
            raise ConfigError(
                f"{head}unknown section [{key}]; known sections: {', '.join(SECTIONS)}"
            )
        if not isinstance(value, dict):
            raise ConfigError(f"{head}[{key}] must be a table")
    for name, known in (("experiment", EXPERIMENT_KEYS), ("evaluator", EVALUATOR_KEYS)):
        check_keys(doc.get(name, {}), f"[{name}]", known, source)
    for name, entry in doc.get("schedules", {}).items():
        if isinstance(entry, dict):
            check_keys(entry, f"[schedules.{name}]", SCHEDULE_KEYS, source)
    return doc


def check_keys(
    table: Mapping[str, Any], where: str, known: tuple[str, ...], source: str = ""
) -> None:
    """Refuse a key of ``table`` that is not in ``known``, naming it and listing the known ones.

    :raises ConfigError: the first unknown key (sorted).
    """
    unknown = sorted(str(k) for k in table if k not in known)
    if unknown:
        head = f"{source}: " if source else ""
        raise ConfigError(f"{head}{where}.{unknown[0]}: unknown key; known: {', '.join(known)}")


def integer(value: Any, where: str, low: int, high: int) -> int:
    """``value`` when it is an integer in ``low..high`` (a bool or a float such as 1.0 is not).

    :param where: the field for the message, e.g. ``[experiment].seed``.
    :raises ConfigError: naming the field and the range.
    """
    if not isinstance(value, int) or isinstance(value, bool) or not low <= value <= high:
        raise ConfigError(f"{where}: an integer in {low}..{high}, got {value!r}")
    return value


def section(doc: Mapping[str, Any], name: str) -> dict[str, Any]:
    """A section of the document, empty when absent."""
    value = doc.get(name, {})
    return dict(value) if isinstance(value, Mapping) else {}


def merge(base: Mapping[str, Any], override: Mapping[str, Any]) -> dict[str, Any]:
    """Merge two documents section by section: ``override``'s keys win (one level deep)."""
    out: dict[str, Any] = {k: dict(v) if isinstance(v, Mapping) else v for k, v in base.items()}
    for key, value in override.items():
        if isinstance(value, Mapping) and isinstance(out.get(key), dict):
            out[key].update(value)
        else:
            out[key] = value
    return out


_SET_PATH = re.compile(r"[A-Za-z0-9_-]+(\.[A-Za-z0-9_-]+)+")


def set_overrides(items: Sequence[str]) -> dict[str, Any]:
    """The document that ``--set SECTION.KEY=VALUE`` options describe, merged in order (a later
    one wins). VALUE is read as a TOML value (``0.01``, ``true``, ``"a b"``, ``[1, 2]``); one
    that is not TOML is taken as a string, so ``--set experiment.schedule=appearance`` needs no
    quotes. Only the shape is checked here: the document goes through the same resolver as the
    file, which names an unknown section or key.

    :raises ConfigError: an item without ``=`` or whose path is not ``SECTION.KEY``.
    """
    out: dict[str, Any] = {}
    for item in items:
        path, eq, text = item.partition("=")
        path, text = path.strip(), text.strip()
        if not eq or _SET_PATH.fullmatch(path) is None:
            raise ConfigError(f"--set {item!r}: SECTION.KEY=VALUE needed, e.g. learner.lr=0.01")
        if "\n" in text or "\r" in text:
            raise ConfigError(f"--set {path}: the value must be on one line")
        try:
            value = tomllib.loads(f"v = {text}")["v"]
        except tomllib.TOMLDecodeError:
            value = text
        table = out
        *parents, last = path.split(".")
        for part in parents:
            child = table.setdefault(part, {})
            if not isinstance(child, dict):
                raise ConfigError(f"--set {path}: {part} is set to a value above")
            table = child
        table[last] = value
    return check_document(out, "--set")


CHECKPOINT_EVERY = 5000
"""Default training steps between checkpoints (``[experiment].checkpoint_every``)."""


def checkpoint_every(doc: Mapping[str, Any]) -> int:
    """Training steps between the services' checkpoints: the same cut for all three, so a
    restarted service catches up from a point the others still hold.

    :raises ConfigError: not an integer in 1..`MAX_STEPS`.
    """
    value = section(doc, "experiment").get("checkpoint_every", CHECKPOINT_EVERY)
    return integer(value, "[experiment].checkpoint_every", 1, MAX_STEPS)


STALL_TIMEOUT = 300.0
"""Default seconds without progress after which ``trackshift up`` stops a run
(``[experiment].stall_timeout``; 0 disables the watchdog)."""


def stall_timeout(doc: Mapping[str, Any]) -> float:
    """Seconds without progress before ``trackshift up`` stops the run (0: never). How a run is
    watched, not what it computes: a resumed run may change it.

    :raises ConfigError: not a number >= 0.
    """
    value = section(doc, "experiment").get("stall_timeout", STALL_TIMEOUT)
    if (
        not isinstance(value, int | float)
        or isinstance(value, bool)
        or not 0 <= value < float("inf")
    ):
        raise ConfigError(
            f"[experiment].stall_timeout: seconds >= 0 (0 disables the watchdog), got {value!r}"
        )
    return float(value)


def seed_of(doc: Mapping[str, Any]) -> int:
    """The experiment seed (``[experiment].seed``, default 1).

    :raises ConfigError: not an integer in 0..`MAX_SEED`.
    """
    return integer(section(doc, "experiment").get("seed", 1), "[experiment].seed", 0, MAX_SEED)


MAX_TRAIN_ENVS = 64
"""Upper bound of ``[experiment].train_envs`` (a typo guard, not a limit of the design)."""


def _positive_int(doc: Mapping[str, Any], field: str, default: int, top: int) -> int:
    return integer(section(doc, "experiment").get(field, default), f"[experiment].{field}", 1, top)


def train_envs(doc: Mapping[str, Any]) -> int:
    """Training env instances the learner acts in at once (``[experiment].train_envs``, default
    1): batched inference over their states, one update per environment step, each instance
    running every sub-task for ``steps // train_envs`` steps (docs/ARCHITECTURE.md, "Several
    training envs").

    :raises ConfigError: not an integer in 1..`MAX_TRAIN_ENVS`, or more than one env with the
        realtime clock (its held-command semantics are per env and are not built for a batch).
    """
    n = _positive_int(doc, "train_envs", 1, MAX_TRAIN_ENVS)
    if n > 1 and section(doc, "experiment").get("realtime", False) is True:
        raise ConfigError("[experiment].train_envs: more than one needs the lockstep clock "
                          "(realtime = false)")  # fmt: skip
    return n


def sim_processes(doc: Mapping[str, Any]) -> int:
    """Simulator processes the training envs are spread over (``[experiment].sim_processes``,
    default 1): process k serves envs k, k + P, k + 2P, ...; process 0 also serves the
    evaluator's envs.

    :raises ConfigError: not an integer in 1..train_envs.
    """
    return _positive_int(doc, "sim_processes", 1, train_envs(doc))
