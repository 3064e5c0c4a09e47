"""A run directory: what a run writes there, and ``up``'s policy for one it finds (resume the
same experiment, refuse another's, clear it for ``--fresh``).

The layout, by the writers: ``config.json`` (``up``, the resolved experiment), ``results.json``
(the evaluator, atomically and last: its presence means the run is complete), ``episodes.csv``,
``metrics.csv`` (as the run goes), ``tensorboard/`` (when switched on) and ``traces/`` (the
evaluator), ``state/`` (the simulator's checkpoints and action log),
``checkpoints/`` and ``snapshots/`` (the learner), ``stats/<service>.json`` (every service),
``recordings/`` (the evaluator's Rerun files), ``tracks/`` (the simulator's track centre lines,
drawn by the recording), ``logs/<service>.log`` (``up``), and the lock
files ``.<owner>.lock``.
"""

from __future__ import annotations

import contextlib
import json
import shutil
from pathlib import Path
from typing import TYPE_CHECKING, Any

from services.common.config_file import ConfigError
from services.common.runlock import RunDirInUse, is_lock_file, probe
from services.common.track_lines import TRACKS_DIR

# The report and `view` read the layout from here: what resuming needs is imported where it is
# used, so that they do not pay for numpy.
if TYPE_CHECKING:
    from trackshift.experiment import Experiment

CONFIG = "config.json"
RESULTS = "results.json"
EPISODES = "episodes.csv"
METRICS = "metrics.csv"
TENSORBOARD = "tensorboard"
TRACES = "traces"
STATE = "state"
CHECKPOINTS = "checkpoints"
SNAPSHOTS = "snapshots"
STATS = "stats"
RECORDINGS = "recordings"
LOGS = "logs"
TRACKS = TRACKS_DIR

RUN_FILES = frozenset({CONFIG, RESULTS, EPISODES, METRICS})
RUN_FOLDERS = frozenset(
    {CHECKPOINTS, LOGS, RECORDINGS, SNAPSHOTS, STATE, STATS, TENSORBOARD, TRACES, TRACKS}
)
"""A run directory's own sub-folders (never a run directory themselves)."""
RUN_ENTRIES = RUN_FILES | RUN_FOLDERS
"""What a run writes into its directory (besides the services' ``.<name>.*.tmp`` files)."""
RESUME_STATE = (CHECKPOINTS, SNAPSHOTS, STATE)
"""The entries a service resumes from."""


def run_dir_of(out: Path, preset: str, seed: int) -> Path:
    """Where a sweep's run of ``preset`` and ``seed`` lives under ``out``:
    ``<out>/<preset>/seed<seed>`` (the driver's run directories and a Ray worker's alike)."""
    return out / preset / f"seed{seed}"


def is_run_dir(path: Path) -> bool:
    """Whether ``path`` holds a run, finished or partial (a results.json or a config.json)."""
    return (path / RESULTS).is_file() or (path / CONFIG).is_file()


def log_path(run_dir: Path, service: str) -> Path:
    """Where ``up`` keeps a service's output."""
    return run_dir / LOGS / f"{service}.log"


def stats_path(run_dir: Path, service: str) -> Path:
    """A service's stats file (its counters, e.g. the messages it rejected)."""
    return run_dir / STATS / f"{service}.json"


def _flatten(value: Any, path: str, out: dict[str, Any]) -> None:
    if isinstance(value, dict):
        for key, item in value.items():
            _flatten(item, f"{path}.{key}" if path else str(key), out)
    elif isinstance(value, list):
        for i, item in enumerate(value):
            _flatten(item, f"{path}[{i}]", out)
        if not value:
            out[path] = []
    else:
        out[path] = value


def document_differences(stored: dict[str, Any], new: dict[str, Any]) -> list[str]:
    """The fields where two resolved experiment documents differ, the run id and the stall
    timeout left aside, as ``"experiment.seed: 3 in the run directory, 4 now"``."""
    flat: list[dict[str, Any]] = []
    for doc in (stored, new):
        out: dict[str, Any] = {}
        _flatten(json.loads(json.dumps(doc)), "", out)  # tuples and lists alike, as in JSON
        out.pop("experiment.run_id", None)
        out.pop("experiment.stall_timeout", None)  # how `up` watches, not what runs
        out.pop("evaluator.tensorboard", None)  # another view of metrics.csv, nothing more
        flat.append(out)
    old, now = flat
    missing = object()
    diffs = []
    for key in sorted(set(old) | set(now)):
        a, b = old.get(key, missing), now.get(key, missing)
        if a != b:
            was = "unset" if a is missing else json.dumps(a)
            becomes = "unset" if b is missing else json.dumps(b)
            diffs.append(f"{key}: {was} in the run directory, {becomes} now")
    return diffs


def _is_run_entry(path: Path) -> bool:
    name = path.name
    return (
        name in RUN_ENTRIES
        or (name.startswith(".") and name.endswith(".tmp"))
        or is_lock_file(name)  # `up`'s and the services' .<owner>.lock
    )


def check_clearable(run_dir: Path, instead: str = "choose another --out") -> None:
    """``--fresh``'s check, made before anything is written there.

    :param instead: what the refusal suggests besides removing the directory by hand.
    :raises ConfigError: ``run_dir`` is not a directory, or holds something a run does not
        write (a mistyped ``--out`` must not cost anyone their files).
    """
    if not run_dir.exists():
        return
    if not run_dir.is_dir():
        raise ConfigError(f"--out: {run_dir} is not a directory")
    foreign = sorted(p.name for p in run_dir.iterdir() if not _is_run_entry(p))
    if foreign:
        raise ConfigError(
            f"--fresh: {run_dir} holds files a run does not write ({', '.join(foreign[:5])}); "
            f"not clearing it: remove it yourself or {instead}"
        )


def clear_run_dir(run_dir: Path, instead: str = "choose another --out") -> bool:
    """``--fresh``: remove a run directory; False when there was none. Lock files stay (the
    caller holds its own; removing one a process is opening would let two hold "the" lock),
    and so does the directory when any is left. The caller holds ``up``'s lock and has seen
    :func:`in_use` say no, so that nothing is writing there meanwhile.

    :raises ConfigError: see :func:`check_clearable`.
    """
    check_clearable(run_dir, instead)
    if not run_dir.exists():
        return False
    for entry in run_dir.iterdir():
        if is_lock_file(entry.name):
            continue
        if entry.is_dir() and not entry.is_symlink():
            shutil.rmtree(entry)
        else:
            entry.unlink()
    with contextlib.suppress(OSError):
        run_dir.rmdir()  # only when empty
    return True


def resume_experiment(
    run_dir: Path, exp: Experiment, run_id_given: str | None = None
) -> tuple[Experiment, bool]:
    """The experiment to run in ``run_dir``: ``exp`` in a new directory, or the one stored in
    the directory's ``config.json`` (its run id with it) when that is the same experiment.

    :param run_id_given: the run id the options or the file asked for, if any: it must then be
        the stored one.
    :returns: (experiment, whether a partial run is resumed)
    :raises ConfigError: the directory holds another experiment (the differences named), a run's
        files without a config.json, a realtime run, a run with several training envs, or one
        whose snapshots are of another format (:func:`check_snapshots`), or one whose learner
        must start over where the simulator can no longer make its frames
        (:func:`check_learner_can_catch_up`).
    """
    from trackshift.experiment import resolve_experiment

    config_path = run_dir / CONFIG
    hint = "choose another --out, or pass --fresh to clear it and start over"
    if not config_path.is_file():
        state = [name for name in RESUME_STATE if (run_dir / name).exists()]
        if state:
            raise ConfigError(
                f"{run_dir} holds a run's state ({', '.join(state)}) but no config.json, so "
                f"which experiment it belongs to is unknown; {hint}"
            )
        return exp, False
    try:
        stored = resolve_experiment(json.loads(config_path.read_text()))
    except (OSError, ValueError) as exc:  # ConfigError is a ValueError
        raise ConfigError(f"{config_path}: not a usable experiment ({exc}); {hint}") from exc
    problems = document_differences(stored.document, exp.document)
    if run_id_given is not None and run_id_given != stored.run_id:
        problems.insert(0, f"run id: {stored.run_id} in the run directory, {run_id_given} now")
    if problems:
        more = f"; and {len(problems) - 6} more" if len(problems) > 6 else ""
        shown = "; ".join(problems[:6]) + more
        raise ConfigError(f"{run_dir} holds a partial run of another experiment ({shown}); {hint}")
    if stored.sim.realtime and any((run_dir / n).exists() for n in RESUME_STATE):
        raise ConfigError(
            f"{run_dir} holds a partial realtime run, which cannot resume (the wall clock does "
            f"not checkpoint the training env); {hint}"
        )
    if stored.sim.train_envs > 1:
        raise ConfigError(
            f"{run_dir} holds a partial run: a run with train_envs > 1 cannot be resumed (no "
            "checkpoints); rerun with --fresh"
        )
    check_snapshots(run_dir)
    check_learner_can_catch_up(run_dir)
    return stored, True


def check_learner_can_catch_up(run_dir: Path) -> None:
    """Refuse a partial run whose learner checkpoint is gone while the simulator's is past step
    0 and its action log too short to make every frame since step 0 again: the learner would
    start over at frame 0, the simulator could serve it only from its newest checkpoint, and
    the run would stall at its first step. (A learner checkpoint behind the simulator's by a
    period is normal, a kill between the two writes: the log holds that period.)

    :param run_dir: the run directory.
    :raises ConfigError: naming the missing file, the simulator's step and the log's length.
    """
    from services.common.statefile import LEARNER_FILE
    from services.simulator.journal import ACTION_LOG, ActionLog, latest_position

    state = run_dir / STATE
    position = latest_position(state)
    if position is None or (run_dir / LEARNER_FILE).exists():
        return
    step = position[0]
    logged = len(ActionLog.read(state / ACTION_LOG))
    if logged < step:
        raise ConfigError(
            f"{run_dir}: the learner's checkpoint ({LEARNER_FILE}) is missing, so the learner "
            f"would start over at step 0, but the simulator's newest checkpoint is at step "
            f"{step} and its action log ({STATE}/{ACTION_LOG}) holds {logged} actions, too few "
            "to make the frames since step 0 again; rerun with --fresh"
        )


def check_snapshots(run_dir: Path) -> None:
    """Refuse a partial run whose snapshots another build wrote: the evaluator refuses every
    snapshot of another format, so the run would wait for policies that never come. The first
    snapshot is enough: a run whose snapshots are of another format is never resumed, so every
    snapshot of a run is of the format of the build that started it.

    :param run_dir: the run directory.
    :raises ConfigError: naming the file, its format and what to do.
    """
    from protocol.codec import ProtocolError, decode
    from protocol.messages import PolicySnapshot
    from services.policy.snapshot import SNAPSHOT_FORMAT

    snaps = sorted((run_dir / SNAPSHOTS).glob("v*.snap"))
    if not snaps:
        return
    try:
        snap = decode(snaps[0].read_bytes(), PolicySnapshot)
    except (OSError, ProtocolError):
        return  # not ours to judge: the learner counts an unreadable snapshot as a rejection
    fmt = snap.metadata.get("format")
    if fmt != SNAPSHOT_FORMAT:
        raise ConfigError(
            f"{SNAPSHOTS}/{snaps[0].name} in {run_dir}: snapshot format {fmt!r}, this trackshift "
            f"reads only {SNAPSHOT_FORMAT} (written by an older build); rerun with --fresh"
        )


def resume_note(run_dir: Path, exp: Experiment) -> str:
    """One line on where a resumed run picks up (the simulator's checkpoint and action log)."""
    from services.common.statefile import EVALUATOR_FILE, LEARNER_FILE
    from services.simulator.journal import ACTION_LOG, ActionLog, latest_position

    total = sum(t.steps for t in exp.sim.schedule.subtasks)
    head = f"trackshift up: resuming run {exp.run_id} in {run_dir}"
    position = latest_position(run_dir / STATE)
    if position is None:
        return f"{head}: no checkpoint yet, training starts at step 0 of {total}"
    step, seq = position
    logged = sum(1 for s, _ in ActionLog.read(run_dir / STATE / ACTION_LOG) if s >= seq)
    where = step + logged
    files = (("learner", LEARNER_FILE), ("evaluator", EVALUATOR_FILE))
    others = [name for name, path in files if (run_dir / path).is_file()]
    them = f"; the {' and the '.join(others)} from their own checkpoints" if others else ""
    return (
        f"{head}: training from step {where} of {total} (simulator checkpoint at step "
        f"{step} + {logged} logged actions){them}"
    )


def service_lock_owners(run_dir: Path) -> list[str]:
    """The services whose lock files are in ``run_dir`` (held or left behind)."""
    try:
        names = sorted(p.name for p in run_dir.iterdir() if is_lock_file(p.name))
    except OSError:
        return []
    return [n[1 : -len(".lock")] for n in names if n != ".up.lock"]


def in_use(run_dir: Path) -> RunDirInUse | None:
    """Whether a service holds ``run_dir`` (any shard count, started by ``up`` or by hand):
    the refusal to raise, or None."""
    for owner in service_lock_owners(run_dir):
        busy = probe(run_dir, owner)
        if busy is not None:
            return busy
    return None
