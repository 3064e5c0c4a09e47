"""Finding and loading run directories for ``trackshift report``.

A run directory is what ``trackshift up --run-dir DIR`` writes: ``config.json``, ``results.json``
(schema ``trackshift.results/1``, ``/2`` or ``/3``), ``episodes.csv`` and, from schema 2 on,
``traces/``.
Each argument of the report is a run directory or a directory holding run directories at any
depth. Anything that cannot be reported is named with a reason (:class:`Skipped`) instead of
stopping the report: a partial run (no results.json yet), a foreign results.json, a broken file.
"""

from __future__ import annotations

import csv
import json
import math
from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from protocol.actions import N_ACTIONS
from trackshift.run.rundir import CONFIG, EPISODES, RESULTS, RUN_FOLDERS, TRACES, is_run_dir

SCHEMAS = {"trackshift.results/1": 1, "trackshift.results/2": 2, "trackshift.results/3": 3}
PHASE_KEYS = ("sum_reward", "episodes", "mean_episode_return", "reward_per_step", "steps")
EPISODE_HEADER = ["subtask", "episode", "start_step", "length", "return", "end"]
EPISODE_ENDS = ("terminated", "truncated", "open")


class RunError(Exception):
    """Why a directory cannot be reported (the message names the file and field)."""


@dataclass(frozen=True)
class Skipped:
    """A path the report left out, and why."""

    path: Path
    reason: str


@dataclass(frozen=True)
class Episode:
    """One row of ``episodes.csv``: Sigma_e of one training episode and its length."""

    subtask: int
    episode: int
    start_step: int
    length: int
    episode_return: float
    end: str


@dataclass(frozen=True)
class Trace:
    """One evaluation's first steps (``traces/*.json``): deviation and actions per step."""

    policy_version: int | None
    after_subtask: int
    setting_index: int
    setting: dict[str, Any]
    deviation: list[float | None]
    actions: list[int]


@dataclass
class Run:
    """One reported run: its results and whatever else its directory holds."""

    path: Path
    results: dict[str, Any]
    schema_version: int
    config: dict[str, Any] | None = None
    episodes: list[Episode] | None = None
    traces: list[Trace] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)
    """What this run lacks and which figures or tables therefore leave it out."""

    @property
    def run_id(self) -> str:
        return str(self.results["run_id"])

    @property
    def preset(self) -> str:
        return str(self.results["preset"])

    @property
    def seed(self) -> int:
        return int(self.results["seed"])

    @property
    def subtasks(self) -> list[dict[str, Any]]:
        return list(self.results["subtasks"])

    @property
    def tracks(self) -> tuple[str, ...]:
        return tuple(str(s["track"]) for s in self.results["subtasks"])

    @property
    def matrix(self) -> dict[str, Any] | None:
        m = self.results.get("matrix")
        return m if isinstance(m, dict) else None

    @property
    def complete_grid(self) -> list[list[float]] | None:
        """The matrix's reward per step when every cell was evaluated; None otherwise."""
        grid = (self.matrix or {}).get("reward_per_step")
        if grid is None or any(v is None for row in grid for v in row):
            return None
        return [[float(v) for v in row] for row in grid]

    @property
    def learning_curve(self) -> list[dict[str, Any]]:
        curve = self.results.get("learning_curve")
        return list(curve) if isinstance(curve, list) else []

    boundaries: Boundaries | None = None
    """The learner's detected sub-task shifts against the true ones (runs whose learner was
    not told the sub-tasks), checked as data; None otherwise."""


@dataclass(frozen=True)
class Boundaries:
    """``results.json``'s ``boundaries``: the mode, the detector, each true shift's delay
    (None: missed) and the false alarms per 100,000 steps (docs/METRICS.md)."""

    mode: str
    detector: str | None
    delays: list[int | None]
    false_alarms_per_100k: float
    revisits: list[tuple[int, int]] | None = None
    """(task, earlier task) of each return the learner recognised (``recognise``); None when
    it did not recognise tasks."""


def read_boundaries(raw: Any) -> Boundaries:
    """Check and keep ``results.json``'s ``boundaries`` object.

    :raises RunError: naming the malformed part.
    """
    if not isinstance(raw, dict):
        raise RunError("boundaries: expected an object")
    mode, detector, shifts = raw.get("mode"), raw.get("detector"), raw.get("shifts")
    rate = raw.get("false_alarms_per_100k")
    if mode not in ("detected", "none"):
        raise RunError(f"boundaries.mode: expected detected or none, got {mode!r}")
    if detector is not None and not isinstance(detector, str):
        raise RunError("boundaries.detector: expected a name or null")
    if not isinstance(shifts, list):
        raise RunError("boundaries.shifts: expected a list")
    delays: list[int | None] = []
    for i, shift in enumerate(shifts):
        delay = shift.get("delay") if isinstance(shift, dict) else "?"
        if delay is not None and (type(delay) is not int or delay < 0):
            raise RunError(f"boundaries.shifts[{i}].delay: expected a step count or null")
        delays.append(delay)
    if not isinstance(rate, int | float) or isinstance(rate, bool):
        raise RunError("boundaries.false_alarms_per_100k: expected a number")
    if not math.isfinite(rate) or rate < 0:
        raise RunError("boundaries.false_alarms_per_100k: expected a finite rate >= 0")
    return Boundaries(str(mode), detector, delays, float(rate), _revisits(raw.get("revisits")))


def _revisits(raw: Any) -> list[tuple[int, int]] | None:
    """``boundaries.revisits`` ([step, task, earlier] each) as (task, earlier) pairs.

    :raises RunError: not a list of such triples.
    """
    if raw is None:
        return None
    if not isinstance(raw, list):
        raise RunError("boundaries.revisits: expected a list")
    out = []
    for i, item in enumerate(raw):
        ok = isinstance(item, list) and len(item) == 3
        if not ok or not all(type(v) is int and v >= 0 for v in item) or item[2] >= item[1]:
            raise RunError(f"boundaries.revisits[{i}]: expected [step, task, earlier < task]")
        out.append((item[1], item[2]))
    return out


# -- discovery ------------------------------------------------------------------------------
def find_run_dirs(arguments: Iterable[str | Path]) -> tuple[list[Path], list[Skipped]]:
    """Run directories under the given paths (each a run dir or a folder of them), sorted.

    :param arguments: the report's command-line paths.
    :returns: the run directories found, and the arguments that held none (with the reason).
    """
    found: list[Path] = []
    skipped: list[Skipped] = []
    seen: set[Path] = set()
    for arg in arguments:
        root = Path(arg)
        if not root.exists():
            skipped.append(Skipped(root, "does not exist"))
            continue
        if not root.is_dir():
            skipped.append(Skipped(root, "not a directory (give a run directory or a folder)"))
            continue
        runs = [root] if is_run_dir(root) else _search(root)
        if not runs:
            skipped.append(
                Skipped(root, "no run directory inside (none holds results.json or config.json)")
            )
        for run in runs:
            key = run.resolve()
            if key not in seen:
                seen.add(key)
                found.append(run)
    return found, skipped


def _search(root: Path) -> list[Path]:
    out: list[Path] = []
    try:
        children = sorted(p for p in root.iterdir() if p.is_dir() and not p.is_symlink())
    except OSError:
        return out
    for child in children:
        if is_run_dir(child):
            out.append(child)
        elif child.name not in RUN_FOLDERS:  # a run's own: never searched for runs
            out.extend(_search(child))
    return out


# -- loading --------------------------------------------------------------------------------
def _read_json(path: Path) -> Any:
    try:
        return json.loads(path.read_text())
    except OSError as exc:
        raise RunError(f"{path.name}: cannot read ({exc.strerror or exc})") from exc
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise RunError(f"{path.name}: not valid JSON ({exc})") from exc


def _number(doc: dict[str, Any], key: str, where: str) -> float:
    value = doc.get(key)
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise RunError(f"results.json: {where}.{key} must be a number, got {value!r}")
    if not math.isfinite(value):
        raise RunError(f"results.json: {where}.{key} is not finite ({value!r})")
    return float(value)


def _phase(doc: Any, where: str) -> None:
    if not isinstance(doc, dict):
        raise RunError(f"results.json: {where} must be an object, got {type(doc).__name__}")
    for key in PHASE_KEYS:
        _number(doc, key, where)


def check_results(doc: Any) -> int:
    """Validate a results document; returns its schema version (1, 2 or 3).

    :param doc: the parsed ``results.json``.
    :raises RunError: naming the first bad field.
    """
    if not isinstance(doc, dict):
        raise RunError("results.json: not a JSON object")
    schema = doc.get("schema")
    if schema not in SCHEMAS:
        known = ", ".join(sorted(SCHEMAS))
        raise RunError(f"results.json: schema {schema!r} is not a trackshift results ({known})")
    for key, kind in (("run_id", str), ("preset", str)):
        if not isinstance(doc.get(key), kind) or not doc[key]:
            raise RunError(f"results.json: {key} must be a non-empty string, got {doc.get(key)!r}")
    if isinstance(doc.get("seed"), bool) or not isinstance(doc.get("seed"), int):
        raise RunError(f"results.json: seed must be an integer, got {doc.get('seed')!r}")
    subs = doc.get("subtasks")
    if not isinstance(subs, list) or not subs:
        raise RunError("results.json: subtasks must be a non-empty list")
    for i, s in enumerate(subs):
        where = f"subtasks[{i}]"
        if not isinstance(s, dict):
            raise RunError(f"results.json: {where} must be an object")
        if not isinstance(s.get("track"), str):
            raise RunError(f"results.json: {where}.track must be a string")
        _phase(s.get("history"), f"{where}.history")
        _phase(s.get("last_policy"), f"{where}.last_policy")
        counts = s["last_policy"].get("action_counts")
        if counts is not None and (
            not isinstance(counts, list)
            or len(counts) != N_ACTIONS
            or any(isinstance(c, bool) or not isinstance(c, int) or c < 0 for c in counts)
        ):
            raise RunError(
                f"results.json: {where}.last_policy.action_counts must be {N_ACTIONS} counts"
            )
    overall = doc.get("overall")
    if not isinstance(overall, dict):
        raise RunError("results.json: overall must be an object")
    _phase(overall.get("history"), "overall.history")
    _phase(overall.get("last_policy"), "overall.last_policy")
    version = SCHEMAS[schema]
    if version >= 2:
        _check_matrix_field(doc.get("matrix"), len(subs))
    if version >= 3:
        _check_version3_fields(doc, len(subs))
    return version


def _check_matrix_field(matrix: Any, n: int) -> None:
    if matrix is None:
        return  # a /2 run may have skipped the matrix; figures and tables say so
    if not isinstance(matrix, dict):
        raise RunError("results.json: matrix must be an object or null")
    grid = matrix.get("reward_per_step")
    if not isinstance(grid, list) or len(grid) != n + 1:
        raise RunError(f"results.json: matrix.reward_per_step must have {n + 1} rows (v0 + {n})")
    for r, row in enumerate(grid):
        if not isinstance(row, list) or len(row) != n:
            raise RunError(f"results.json: matrix.reward_per_step[{r}] must have {n} columns")
        for c, v in enumerate(row):
            if v is None:
                continue  # a cell the run did not evaluate
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
                raise RunError(
                    f"results.json: matrix.reward_per_step[{r}][{c}] must be a finite number "
                    f"or null, got {v!r}"
                )


def _check_version3_fields(doc: dict[str, Any], n: int) -> None:
    """``setting_of_column``, ``matrix_se``, ``matrix_blocks`` and ``train_curve``: present and
    of the matrix's shape (their values are the evaluator's; only their form is checked)."""
    firsts = doc.get("setting_of_column")
    if (
        not isinstance(firsts, list)
        or len(firsts) != n
        or any(isinstance(f, bool) or not isinstance(f, int) or not 0 <= f <= c
               for c, f in enumerate(firsts))
    ):  # fmt: skip
        raise RunError(
            f"results.json: setting_of_column must be {n} column indices, each at most its own"
        )
    for name in ("matrix_se", "matrix_blocks"):
        grid = doc.get(name)
        if not isinstance(grid, list) or len(grid) != n + 1:
            raise RunError(f"results.json: {name} must have {n + 1} rows (v0 + {n})")
        for r, row in enumerate(grid):
            if not isinstance(row, list) or len(row) != n:
                raise RunError(f"results.json: {name}[{r}] must have {n} columns")
    curve = doc.get("train_curve")
    if not isinstance(curve, list) or len(curve) != n:
        raise RunError(f"results.json: train_curve must have {n} sub-tasks")
    for i, points in enumerate(curve):
        if not isinstance(points, list) or not all(
            isinstance(p, list) and len(p) == 3 for p in points
        ):
            raise RunError(
                f"results.json: train_curve[{i}] must be [end step, reward per step, line "
                "losses] points"
            )


def read_episodes(path: Path) -> list[Episode]:
    """Parse ``episodes.csv``.

    :param path: the file.
    :raises RunError: naming the line and column that is wrong.
    """
    try:
        text = path.read_text()
    except (OSError, UnicodeDecodeError) as exc:
        raise RunError(f"episodes.csv: cannot read ({exc})") from exc
    rows = list(csv.reader(text.splitlines()))
    if not rows or rows[0] != EPISODE_HEADER:
        raise RunError(f"episodes.csv: header must be {','.join(EPISODE_HEADER)}")
    out: list[Episode] = []
    for line, row in enumerate(rows[1:], start=2):
        if not row:
            continue
        if len(row) != len(EPISODE_HEADER):
            raise RunError(f"episodes.csv line {line}: expected 6 columns, got {len(row)}")
        try:
            ep = Episode(int(row[0]), int(row[1]), int(row[2]), int(row[3]), float(row[4]), row[5])
        except ValueError as exc:
            raise RunError(f"episodes.csv line {line}: {exc}") from exc
        if ep.end not in EPISODE_ENDS or not math.isfinite(ep.episode_return) or ep.length < 0:
            raise RunError(f"episodes.csv line {line}: bad row {','.join(row)}")
        out.append(ep)
    return out


def read_trace(path: Path) -> Trace:
    """Parse one ``traces/*.json``.

    :param path: the file.
    :raises RunError: naming the file and field.
    """
    doc = _read_json(path)
    name = f"traces/{path.name}"
    if not isinstance(doc, dict):
        raise RunError(f"{name}: not a JSON object")
    dev = doc.get("deviation")
    acts = doc.get("actions", [])
    if not isinstance(dev, list) or not all(
        d is None or (isinstance(d, (int, float)) and not isinstance(d, bool)) for d in dev
    ):
        raise RunError(f"{name}: deviation must be a list of numbers or null")
    if not isinstance(acts, list) or not all(isinstance(a, int) for a in acts):
        raise RunError(f"{name}: actions must be a list of integers")
    after = doc.get("after_subtask")
    index = doc.get("setting_index")
    if not isinstance(after, int) or not isinstance(index, int):
        raise RunError(f"{name}: after_subtask and setting_index must be integers")
    raw_setting = doc.get("setting")
    setting: dict[str, Any] = raw_setting if isinstance(raw_setting, dict) else {}
    version = doc.get("policy_version")
    return Trace(
        version if isinstance(version, int) else None,
        after,
        index,
        setting,
        [None if d is None else float(d) for d in dev],
        [int(a) for a in acts],
    )


def load_run(path: Path) -> Run:
    """Load a run directory; the parts beyond results.json are optional (noted when absent).

    :param path: the run directory.
    :raises RunError: when results.json is missing, foreign or malformed.
    """
    results_path = path / RESULTS
    if not results_path.is_file():
        raise RunError("partial run: no results.json (the run did not finish)")
    results = _read_json(results_path)
    version = check_results(results)
    run = Run(path=path, results=results, schema_version=version)
    if (path / CONFIG).is_file():
        try:
            cfg = _read_json(path / CONFIG)
            run.config = cfg if isinstance(cfg, dict) else None
        except RunError as exc:
            run.notes.append(str(exc))
    episodes_path = path / EPISODES
    if episodes_path.is_file():
        try:
            run.episodes = read_episodes(episodes_path)
        except RunError as exc:
            run.notes.append(f"{exc}: score figure left out")
    else:
        run.notes.append("no episodes.csv: score figure left out")
    trace_dir = path / TRACES
    if trace_dir.is_dir():
        for tp in sorted(trace_dir.glob("*.json")):
            try:
                run.traces.append(read_trace(tp))
            except RunError as exc:
                run.notes.append(f"{exc}: trace left out")
    if version < 2:
        run.notes.append(
            "schema /1: no task x policy matrix, transfer or learning curve "
            "(their figures and tables leave this run out)"
        )
    else:
        if run.matrix is None:
            run.notes.append("no matrix in results.json: heat map and transfer left out")
        if not run.learning_curve:
            run.notes.append(f"no learning curve: {no_curve_reason(run)}")
    if "boundaries" in results:
        try:
            run.boundaries = read_boundaries(results["boundaries"])
        except RunError as exc:
            run.notes.append(f"{exc}: the boundaries table leaves this run out")
    return run


def no_curve_reason(run: Run) -> str:
    """Why a run of schema 2 or 3 holds no learning-curve point, from its config.json."""
    cfg = run.config or {}
    learner, evaluator = cfg.get("learner"), cfg.get("evaluator")
    period = learner.get("snapshot_period") if isinstance(learner, dict) else None
    steps = evaluator.get("curve_steps") if isinstance(evaluator, dict) else None
    trained = sum(int(s.get("train_steps", 0)) for s in run.subtasks)
    if period == 0:
        return "periodic snapshots were off ([learner].snapshot_period = 0)"
    if steps == 0:
        return "periodic evaluation was off ([evaluator].curve_steps = 0)"
    if isinstance(period, int) and trained < period:
        return (f"its {trained:,} training steps are fewer than [learner].snapshot_period "
                f"({period:,})")  # fmt: skip
    return "no periodic snapshot was evaluated (builds before the learning curve took none)"


def load_runs(arguments: Iterable[str | Path]) -> tuple[list[Run], list[Skipped]]:
    """Every reportable run under the arguments, and every skipped path with its reason.

    :param arguments: run directories or folders of them.
    """
    dirs, skipped = find_run_dirs(arguments)
    runs: list[Run] = []
    for d in dirs:
        try:
            runs.append(load_run(d))
        except RunError as exc:
            skipped.append(Skipped(d, str(exc)))
    return runs, skipped
