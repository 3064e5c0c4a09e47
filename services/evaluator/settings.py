"""The evaluator's part of the experiment file."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from services.common.config_file import (
    EVALUATOR_KEYS,
    MAX_START_HEADING_DEG,
    MAX_START_OFFSET,
    MAX_STEPS,
    ConfigError,
    check_keys,
    integer,
    section,
    seed_of,
    train_envs,
)
from services.common.schedule_facts import ScheduleFacts, schedule_facts


@dataclass(frozen=True)
class EvaluatorSettings:
    """What the evaluator service needs."""

    preset: str
    """The learner preset's name, recorded in results.json."""
    seed: int
    """Experiment seed: seeds the evaluation envs and the greedy tie-breaks."""
    eval_steps: int
    """Evaluation steps (actions) per frozen policy: the paper's 5,000."""
    matrix: bool = True
    """Evaluate the untrained and every frozen policy on every sub-task's setting (the task x
    policy matrix behind forgetting and transfer); False: only each sub-task's own policy."""
    curve_steps: int = 500
    """Steps of each learning-curve evaluation (of the learner's periodic snapshots, taken every
    ``[learner].snapshot_period`` steps); 0 = none. The default, 500 per 10,000 training steps,
    keeps the curve's cost at about 5% of the training's (docs/CONFIG.md)."""
    record: bool = True
    """Write the Rerun recording (``recordings/*.rrd`` in the run directory)."""
    train_envs: int = 1
    """Training envs the learner acts in (``[experiment].train_envs``). The history metrics and
    episodes come from the first (``train``); the others run the same schedule in step with it
    and count in the timing's ``env_steps_per_s``."""
    schedule: ScheduleFacts | None = None
    """The training schedule, resolved as the simulator resolves it: sub-task events, policy
    announcements and snapshots that contradict it are refused. None: not known, believed."""
    eval_blocks: int = 1
    """Blocks a matrix cell's ``eval_steps`` are split into, each on a freshly opened env (a
    new episode, wheel bias and start pose): the cell's standard error comes from them."""
    eval_start_offset: float = 0.0
    """World ``start_offset`` of every evaluation env (metres; 0: the setting's own)."""
    eval_start_heading_deg: float = 0.0
    """World ``start_heading_deg`` of every evaluation env (degrees; 0: the setting's own)."""
    curve_window: int = 500
    """Training steps per window of the training curve (``train_curve`` in results.json)."""
    rerun_connect: str | None = None
    """Also stream the recording to a Rerun viewer at this gRPC URL (``--rerun-connect`` of
    ``trackshift evaluator`` and ``trackshift up``); not part of the experiment: the results do
    not depend on it, so it is a flag, not a field of the experiment file."""
    tensorboard: bool = False
    """Also write ``metrics.csv``'s rows as TensorBoard event files (``tensorboard/`` in the run
    directory; needs the optional ``tensorboard`` package)."""
    boundaries: str = "announced"
    """The learner's ``[learner].boundaries``: with "detected" or "none" results.json scores
    the learner's detections against the true shifts (``boundaries``)."""
    detector: str | None = None
    """The learner's ``[learner].detector`` when it detects, for results.json."""

    def eval_overrides(self) -> dict[str, float]:
        """The world overrides laid over every evaluation env's setting: only those that are
        on, so an evaluator without them opens exactly the settings' envs."""
        out = {}
        if self.eval_start_offset > 0:
            out["start_offset"] = self.eval_start_offset
        if self.eval_start_heading_deg > 0:
            out["start_heading_deg"] = self.eval_start_heading_deg
        return out


def resolve(doc: dict[str, Any]) -> EvaluatorSettings:
    """Resolve the evaluator settings from an experiment document.

    :raises ConfigError: with the field named.
    """
    exp = section(doc, "experiment")
    seed = seed_of(doc)
    steps = integer(exp.get("eval_steps", 5000), "[experiment].eval_steps", 1, MAX_STEPS)
    preset = exp.get("preset", "qtable")
    if not isinstance(preset, str):
        raise ConfigError(f"[experiment].preset: must be a string, got {preset!r}")
    ev = section(doc, "evaluator")
    check_keys(ev, "[evaluator]", EVALUATOR_KEYS)
    record = ev.get("record", True)
    if not isinstance(record, bool):
        raise ConfigError(f"[evaluator].record: must be true or false, got {record!r}")
    matrix = ev.get("matrix", True)
    if not isinstance(matrix, bool):
        raise ConfigError(f"[evaluator].matrix: must be true or false, got {matrix!r}")
    curve = integer(ev.get("curve_steps", 500), "[evaluator].curve_steps", 0, MAX_STEPS)
    blocks = integer(ev.get("eval_blocks", 1), "[evaluator].eval_blocks", 1, MAX_STEPS)
    if steps % blocks:
        raise ConfigError.of_field(
            "[evaluator].eval_blocks",
            f"must divide [experiment].eval_steps ({steps}) into equal blocks, got {blocks}",
        )
    offset = _number(ev, "eval_start_offset", MAX_START_OFFSET)
    heading = _number(ev, "eval_start_heading_deg", MAX_START_HEADING_DEG)
    window = integer(ev.get("curve_window", 500), "[evaluator].curve_window", 1, MAX_STEPS)
    tensorboard = ev.get("tensorboard", False)
    if not isinstance(tensorboard, bool):
        raise ConfigError(f"[evaluator].tensorboard: must be true or false, got {tensorboard!r}")
    if tensorboard:
        from services.evaluator.tensorboard import check_available

        check_available()  # refused before anything starts, not when the evaluator opens it
    # The learner checks its own section; the evaluator only records what it says.
    learner = section(doc, "learner")
    boundaries = learner.get("boundaries", "announced")
    if not isinstance(boundaries, str):
        raise ConfigError(f"[learner].boundaries: must be a string, got {boundaries!r}")
    detector = learner.get("detector", "page-hinkley") if boundaries == "detected" else None
    if detector is not None and not isinstance(detector, str):
        raise ConfigError(f"[learner].detector: must be a string, got {detector!r}")
    return EvaluatorSettings(
        preset, seed, steps, matrix, curve, record, train_envs(doc), schedule_facts(doc),
        eval_blocks=blocks, eval_start_offset=offset, eval_start_heading_deg=heading,
        curve_window=window, tensorboard=tensorboard, boundaries=boundaries, detector=detector,
    )  # fmt: skip


def _number(ev: dict[str, Any], key: str, top: float) -> float:
    """``[evaluator].<key>`` (default 0): a number in [0, top].

    :raises ConfigError: naming the field and the range.
    """
    value = ev.get(key, 0.0)
    number = isinstance(value, int | float) and not isinstance(value, bool)
    if not number or not 0 <= value <= top:  # NaN fails the comparison too
        raise ConfigError.of_field(f"[evaluator].{key}", f"a number in 0..{top:g}, got {value!r}")
    return float(value)


VIEWER_SCHEMES = ("rerun://", "rerun+http://", "rerun+https://")
"""How a Rerun viewer's gRPC URL starts (rerun-sdk 0.41), e.g.
``rerun+http://127.0.0.1:9876/proxy``."""


def check_viewer_url(url: str, flag: str = "--rerun-connect") -> str:
    """A Rerun viewer URL, checked: a known scheme, a host and port, the ``/proxy`` path.

    :raises ConfigError: naming ``flag`` and the expected form.
    """
    from urllib.parse import urlsplit

    scheme = next((s for s in VIEWER_SCHEMES if url.startswith(s)), None)
    try:
        parts = urlsplit("http://" + url[len(scheme) :]) if scheme else None
        port = parts.port if parts else None
    except ValueError:
        parts = port = None
    if parts is None or not parts.hostname or port is None or parts.path != "/proxy":
        raise ConfigError.of_field(
            flag, f"a Rerun viewer URL like rerun+http://127.0.0.1:9876/proxy, got {url!r}"
        )
    return url


def viewer_listening(url: str, timeout_s: float = 1.0) -> bool:
    """Whether something accepts TCP connections at a viewer URL's host and port (a gRPC sink
    attached to a URL nobody serves blocks for seconds)."""
    import socket
    from urllib.parse import urlsplit

    parts = urlsplit("http://" + url.split("://", 1)[-1])
    try:
        address = (parts.hostname or "127.0.0.1", parts.port or 9876)
        with socket.create_connection(address, timeout_s):
            return True
    except (OSError, ValueError):
        return False
