"""The continual-learning benchmark (docs/RESULTS.md, "The continual-learning benchmark").

Every arm trains the ``revisit`` schedule (straight track: default -> inverted -> crossed wheels,
twice, 10,000 steps a phase) with the in-process runner; every frozen policy is benchmarked on
every setting in 5 blocks of 1,000 steps with varied start poses. References: one single-task
run per setting (10,000 steps on it alone) and a multi-task run (the three settings interleaved
for the schedule's 60,000 steps). Run from the repository root, in a frozen worktree::

    .venv/bin/python experiments/benchmark/run.py search      # the new arms' settings, 2 seeds
    .venv/bin/python experiments/benchmark/run.py choose      # the best of each into chosen.json
    .venv/bin/python experiments/benchmark/run.py benchmark   # arms and references, 10 seeds
    .venv/bin/python experiments/benchmark/run.py collect     # small files into results/
    .venv/bin/python experiments/benchmark/run.py status      # what is finished, what is left

``--out`` (default runs/benchmark) holds the run directories; ``--jobs`` runs at once (default 2);
``--seeds`` per arm; ``--until TIME`` starts only the runs expected to finish by then (each as
long as its cell's finished runs), so that a machine taken away at TIME cuts none off.
Resumable: a finished run (results.json) is skipped, and so is one already collected into
``--dest`` (default results/benchmark: the committed runs, their run directories perhaps gone
with another machine; the search's go to results/benchmark-search); a partial one resumes from
its checkpoints. Runs go seed by seed across the arms, so a study stopped early has
every arm at about the same number of seeds. ``collect`` copies only what ``--dest`` lacks: a
run whose files differ from its copy there is named and left alone (exit status 1), so a
committed result is never overwritten.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import statistics
import subprocess
import sys
import time
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from datetime import datetime, timedelta
from pathlib import Path
from typing import Any

from toml_text import toml_value

HERE = Path(__file__).resolve().parent
SETTINGS: dict[str, dict[str, Any]] = {
    "default": {},
    "inverted": {"scene": "inverted"},
    "crossed": {"crossed_wheels": True},
}
"""The ``revisit`` schedule's settings (services/common/schedule.py REVISIT_SETTINGS)."""
PHASE_STEPS = 10_000
MIX_PERIOD = 500
"""Steps on one setting before the multi-task run moves to the next (each switch a new
episode): a few switches per straight episode's length (~2,000 steps)."""

ARMS = ("dqn-online", "dqn-er", "er-agem", "er-gem", "dqn-ewc", "dqn-gem", "dqn-agem", "dqn-nsr")
"""The arms: fine-tuning and DQN + ER (the baselines), replay-based CL (ER + A-GEM, ER + GEM,
online EWC on ER) and the paper's GEM, A-GEM and NSR+ as its presets have them."""

COMMON = """\
[experiment]
eval_steps = 5000

[evaluator]
record = false
eval_blocks = 5
eval_start_offset = 0.005
eval_start_heading_deg = 10.0
curve_window = 500
curve_steps = 1000
"""
"""What every run of the study shares: evaluation in 5 blocks of 1,000 steps, each a new
episode from a start pose up to 5 mm and 10 degrees off the line, and the training curve in
windows of 500 steps (``curve_steps`` as it resolved before its default moved: the study takes
no periodic snapshots, so none is evaluated, and its config.json stays the same)."""

SEARCH: dict[str, list[dict[str, Any]]] = {
    "dqn-ewc": [{"ewc_lambda": v} for v in (10.0, 100.0, 1000.0)],
    "er-agem": [{"episodic_size": v} for v in (1000, 3000)],
    "er-gem": [{"episodic_size": v} for v in (1000, 3000)],
}
"""The new arms' search: one setting at a time, the rest at the preset's values."""
SEARCH_SEEDS = (101, 102)
"""Seeds of the search, apart from the benchmark's 1..10 so that no benchmark run chose them."""
SEARCH_DIR = "search"
"""The search's runs under ``--out``, collected beside ``--dest`` (:func:`collected_at`)."""


def _subtask(overrides: dict[str, Any], steps: int) -> str:
    return f'  {{ track = "straight", steps = {steps}, overrides = {toml_value(overrides)} }}'


def _schedule(name: str, subtasks: Sequence[str]) -> str:
    rows = ",\n".join(subtasks)
    return f"\n[schedules.{name}]\nsubtasks = [\n{rows},\n]\n"


def _head(schedule: str) -> str:
    """:data:`COMMON` running ``schedule``."""
    return COMMON.replace("[experiment]\n", f'[experiment]\nschedule = "{schedule}"\n')


PINNED_LEARNER: dict[str, Any] = {"snapshot_period": 0}
"""Learner fields pinned to the values the study's first runs resolved to: no periodic
snapshots (the learning curve a later default turned on would add evaluations, and a partial run
would no longer resume under its stored config.json)."""


def _learner(overrides: dict[str, Any]) -> str:
    fields = {**PINNED_LEARNER, **overrides}
    return "\n[learner]\n" + "".join(f"{k} = {toml_value(v)}\n" for k, v in fields.items())


def schedule_config(schedule: str, learner: dict[str, Any]) -> str:
    """An experiment on a named ``schedule`` with the study's evaluation and ``learner``'s
    fields."""
    return _head(schedule) + _learner(learner)


def arm_config(learner: dict[str, Any]) -> str:
    """An arm's experiment: ``revisit`` with the study's evaluation and ``learner``'s fields."""
    return schedule_config("revisit", learner)


def single_config(setting: str) -> str:
    """The single-task reference of ``setting``: the phase on it alone."""
    name = f"single-{setting}"
    return _head(name) + _learner({}) + _schedule(name, [_subtask(SETTINGS[setting], PHASE_STEPS)])


def multitask_config() -> str:
    """The multi-task reference: the settings interleaved for as many steps as the schedule
    has, then one one-step phase per setting. The one-step phases exist so that the
    evaluator's matrix has a column per setting; the multi-task policy is row 1, frozen before
    any of them trained."""
    mixed = {"mix": list(SETTINGS.values()), "mix_period": MIX_PERIOD}
    phases = [_subtask(mixed, 2 * len(SETTINGS) * PHASE_STEPS)]
    phases += [_subtask(ov, 1) for ov in SETTINGS.values()]
    return _head("multitask") + _learner({}) + _schedule("multitask", phases)


def chosen(arm: str) -> dict[str, Any]:
    """The learner fields the search chose for ``arm`` (experiments/benchmark/chosen.json)."""
    path = HERE / "chosen.json"
    if not path.exists():
        return {}
    data = json.loads(path.read_text())
    if not isinstance(data, dict):
        raise SystemExit(f"{path}: expected a mapping of arm -> learner fields")
    value = data.get(arm, {})
    if not isinstance(value, dict):
        raise SystemExit(f"{path}: {arm}: expected a mapping of learner fields")
    return value


@dataclass(frozen=True)
class Job:
    """One run: where it goes, which preset and seed, and its experiment file's text."""

    run_dir: Path
    preset: str
    seed: int
    config: str

    def done(self) -> bool:
        """Finished: results written, or the learner stopped it on a non-finite loss (a
        seeded run diverges again at the same step, so it is not retried)."""
        return (self.run_dir / "results.json").exists() or _diverged(self.run_dir)


def benchmark_jobs(out: Path, seeds: int, only: Sequence[str] = ()) -> list[Job]:
    """Arms and references, seed by seed; ``only`` names the arms to run (and "references"),
    all when empty."""
    jobs = []
    for seed in range(1, seeds + 1):
        for arm in ARMS:
            if only and arm not in only:
                continue
            jobs.append(Job(out / "arms" / arm / f"seed{seed}", arm, seed, arm_config(chosen(arm))))
        if only and "references" not in only:
            continue
        refs = out / "references"
        for setting in SETTINGS:
            single = refs / f"single-{setting}" / f"seed{seed}"
            jobs.append(Job(single, "dqn-er", seed, single_config(setting)))
        multi = refs / "multitask" / f"seed{seed}"
        jobs.append(Job(multi, "dqn-er", seed, multitask_config()))
    return jobs


def unchosen_arms(arms: Iterable[str]) -> list[str]:
    """Of ``arms``, in their order, the searched ones the search has not chosen a setting for
    yet: their runs would train the preset's defaults instead."""
    return [arm for arm in arms if arm in SEARCH and not chosen(arm)]


def unchosen(jobs: Sequence[Job]) -> list[str]:
    """:func:`unchosen_arms` of ``jobs``' arms, in the search's order."""
    presets = {j.preset for j in jobs if "arms" in j.run_dir.parts}
    return unchosen_arms(arm for arm in SEARCH if arm in presets)


def _tag(learner: dict[str, Any]) -> str:
    return "-".join(f"{k}{v:g}" for k, v in learner.items())


def choose(out: Path, dest: Path) -> None:
    """Per searched arm, the setting with the highest mean final average over the search's
    seeds (ties: less mean forgetting), written to ``dest``. A setting with a run that diverged
    (the learner stopped it: a non-finite loss) is out; an arm with a setting whose seeds have
    neither finished nor diverged gets no choice yet. The table of every setting is printed."""
    picks: dict[str, dict[str, Any]] = {}
    for arm, values in SEARCH.items():
        scored = []
        for learner in values:
            where = out / SEARCH_DIR / f"{arm}-{_tag(learner)}"
            if any(_diverged(d) for d in sorted(where.glob("seed*"))):
                print(f"{arm} {learner}: diverged (a non-finite loss stopped a run): out")
                scored.append((len(SEARCH_SEEDS), float("-inf"), float("-inf"), learner))
                continue
            found = sorted(where.glob("seed*/results.json"))
            docs = [json.loads(p.read_text()) for p in found]
            finals = [d["transfer"]["final_average"] for d in docs]
            forgets = [d["transfer"]["mean_forgetting"] for d in docs]
            mean_final = sum(finals) / len(finals) if finals else float("nan")
            mean_forget = sum(forgets) / len(forgets) if forgets else float("nan")
            each = [round(f, 4) for f in finals]
            print(f"{arm} {learner}: {len(docs)} runs, final average {mean_final:.4f} {each}, "
                  f"mean forgetting {mean_forget:.4f}")  # fmt: skip
            scored.append((len(docs), mean_final, -mean_forget, learner))
        if all(n >= len(SEARCH_SEEDS) for n, _, _, _ in scored) and any(
            math.isfinite(final) for _, final, _, _ in scored
        ):
            picks[arm] = max(scored, key=lambda x: (x[1], x[2]))[3]
            print(f"  chosen: {picks[arm]}")
        else:
            print(f"  {arm}: not every setting has {len(SEARCH_SEEDS)} finished runs; no choice")
    dest.write_text(json.dumps(picks, indent=1, sort_keys=True) + "\n")
    print(f"wrote {dest}")


DIVERGED = "diverged.txt"
"""What `collect` keeps of a diverged run: its log's lines that say so (the run has no
results.json, and its log is not among the small files)."""
_STOPPED = "run stopped: loss is"


def _diverged(run_dir: Path) -> bool:
    """The run stopped without results because its learner's loss was not finite: its log
    says so, or the lines `collect` kept of it do."""
    if (run_dir / "results.json").exists():
        return False
    for path in (run_dir / DIVERGED, run_dir / "logs" / "inproc.log"):
        if path.exists() and _STOPPED in path.read_text(errors="replace"):
            return True
    return False


def search_jobs(out: Path) -> list[Job]:
    """Every searched setting of the new arms, on the search's seeds."""
    jobs = []
    for seed in SEARCH_SEEDS:
        for arm, values in SEARCH.items():
            for learner in values:
                run_dir = out / SEARCH_DIR / f"{arm}-{_tag(learner)}" / f"seed{seed}"
                jobs.append(Job(run_dir, arm, seed, arm_config(learner)))
    return jobs


SINGLE_THREADED = {"OPENBLAS_NUM_THREADS": "1", "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}
"""Every run on one thread: torch already is (``torch_threads = 1``), but numpy's BLAS would
start a thread per core for GEM's projection, and two runs' spinning BLAS threads on 2 cores
slowed GEM about five-fold; one thread also keeps a run's summation order independent of the
machine's core count."""


WALL_MARGIN = 1.1
"""A run's expected time over its group's median training time: the last evaluation and the
writing of results.json come after the training clock stops."""


def expected_wall_s(
    jobs: Sequence[Job], out: Path, collected: Path | None = None
) -> dict[Job, float]:
    """Each job's expected seconds, for ``--until``: :data:`WALL_MARGIN` times its cell's
    median (:func:`cell_medians`), else the slowest cell's (a cell not run yet is taken to be as
    slow as any), else 0 (nothing is known)."""
    medians = cell_medians(jobs, out, collected)
    slowest = max(medians.values(), default=0.0)
    return {job: WALL_MARGIN * medians.get(job.run_dir.parent, slowest) for job in jobs}


def parse_until(text: str, now: datetime | None = None) -> datetime:
    """``--until``'s time: ``HH:MM`` (its next occurrence, local time) or an ISO date and time
    (local unless it names its zone), which must be in the future."""
    now = now or datetime.now().astimezone()
    try:
        if len(text) <= 5 and ":" in text:
            hour, minute = (int(part) for part in text.split(":"))
            when = now.replace(hour=hour, minute=minute, second=0, microsecond=0)
            return when if when > now else when + timedelta(days=1)
        when = datetime.fromisoformat(text)
    except ValueError as error:
        raise argparse.ArgumentTypeError(
            f"{text!r}: expected HH:MM or an ISO date and time ({error})"
        ) from None
    when = when if when.tzinfo else when.replace(tzinfo=now.tzinfo)
    if when <= now:
        raise argparse.ArgumentTypeError(f"{text!r} is already past")
    return when


def next_fitting(
    todo: Sequence[Job], expected: dict[Job, float], now: float, until: float | None
) -> Job | None:
    """The first of ``todo`` expected to finish by ``until`` (seconds since the epoch; None: the
    first), so that shorter runs fill the time a longer one would overrun."""
    for job in todo:
        if until is None or now + expected.get(job, 0.0) <= until:
            return job
    return None


def run_jobs(
    jobs: Sequence[Job],
    jobs_at_once: int,
    until: datetime | None = None,
    expected: dict[Job, float] | None = None,
) -> int:
    """Run what is not finished, ``jobs_at_once`` at a time; the failures' count. With
    ``until``, start only runs ``expected`` (seconds, :func:`expected_wall_s`) to finish by
    then, so that no run is cut off half done when the machine is taken away."""
    todo = [j for j in jobs if not j.done()]
    print(f"{len(jobs) - len(todo)} of {len(jobs)} runs finished; {len(todo)} to run", flush=True)
    deadline = until.timestamp() if until is not None else None
    expected = expected or {}
    running: list[tuple[Job, subprocess.Popen[bytes], float]] = []
    failures = 0
    finished = len(jobs) - len(todo)
    while todo or running:
        while len(running) < jobs_at_once:
            job = next_fitting(todo, expected, time.time(), deadline)
            if job is None:
                break
            todo.remove(job)
            job.run_dir.parent.mkdir(parents=True, exist_ok=True)
            config = job.run_dir.parent / f"{job.run_dir.name}.toml"
            config.write_text(job.config)
            argv = [sys.executable, "-m", "trackshift", "up", "--transport", "inproc",
                    "--preset", job.preset, "--seed", str(job.seed), "--config", str(config),
                    "--out", str(job.run_dir), "--quiet"]  # fmt: skip
            env = {**os.environ, **SINGLE_THREADED}
            running.append((job, subprocess.Popen(argv, env=env), time.monotonic()))
        if not running:
            break  # what is left does not fit before ``until``
        time.sleep(2)
        for entry in list(running):
            job, proc, t0 = entry
            code = proc.poll()
            if code is None:
                continue
            running.remove(entry)
            finished += code == 0
            failures += code != 0
            status = "done" if code == 0 else f"FAILED (exit {code})"
            print(f"[{finished}/{len(jobs)}] {job.run_dir}: {status} in "
                  f"{time.monotonic() - t0:.0f} s", flush=True)  # fmt: skip
    if todo and until is not None:
        print(f"{len(todo)} runs left: none expected to finish by {until:%Y-%m-%d %H:%M %Z}",
              flush=True)  # fmt: skip
    return failures


def collected_at(relative: Path, dest: Path) -> Path:
    """Where the run at ``relative`` under ``--out`` is collected: ``dest`` in the same layout,
    but the search's runs in ``dest``'s sibling ``<name>-search`` (results/benchmark-search), so
    that a report of ``dest`` holds the benchmark alone: a search run of the chosen setting has
    that arm's config, and the runs that chose a setting are not fresh seeds of it."""
    if relative.parts and relative.parts[0] == SEARCH_DIR:
        base = dest.resolve()
        return base.parent / f"{base.name}-search" / Path(*relative.parts[1:])
    return dest / relative


def collected_copy(job: Job, out: Path, collected: Path) -> Path:
    """Where ``job``'s run lies among the collected results (:func:`collected_at`)."""
    return collected_at(job.run_dir.relative_to(out), collected)


def _places(job: Job, out: Path, collected: Path | None) -> list[Path]:
    """Where ``job``'s run may be found: its run directory, then its collected copy."""
    if collected is None:
        return [job.run_dir]
    return [job.run_dir, collected_copy(job, out, collected)]


def job_state(job: Job, out: Path, collected: Path | None = None) -> str:
    """``finished``, ``diverged``, ``partial`` (its run directory exists, unfinished) or
    ``to run``; a run already among the collected results (``collected``: ``out``'s layout,
    the run directory perhaps gone) counts as it is there."""
    for run_dir in _places(job, out, collected):
        if (run_dir / "results.json").exists():
            return "finished"
        if _diverged(run_dir):
            return "diverged"
    return "partial" if job.run_dir.is_dir() else "to run"


def not_collected(jobs: Sequence[Job], out: Path, collected: Path) -> list[Job]:
    """``jobs`` less those whose collected copy under ``collected`` (``out``'s layout) is
    finished or diverged: such a run is done even where its run directory is not."""
    return [j for j in jobs if not Job(collected_copy(j, out, collected), j.preset, j.seed,
                                       j.config).done()]  # fmt: skip


def run_uncollected(
    jobs: Sequence[Job],
    out: Path,
    collected: Path,
    jobs_at_once: int,
    until: datetime | None = None,
) -> int:
    """:func:`run_jobs` of the ``jobs`` not collected into ``collected`` yet (those skipped are
    counted on stdout), with ``until``'s expected times from the runs finished so far; the
    failures' count."""
    todo = not_collected(jobs, out, collected)
    if skipped := len(jobs) - len(todo):
        print(f"already collected in {collected}, skipped: {skipped} of {len(jobs)} runs",
              flush=True)  # fmt: skip
    expected = expected_wall_s(jobs, out, collected) if until is not None else None
    return run_jobs(todo, jobs_at_once, until, expected)


def train_wall_s(job: Job, out: Path, collected: Path | None = None) -> float | None:
    """A finished run's wall-clock seconds of training (results.json's ``timing``, the
    evaluations running beside it), from its run directory or its collected copy; None when
    absent or not a positive number (results.json is data, read as such)."""
    for run_dir in _places(job, out, collected):
        try:
            doc = json.loads((run_dir / "results.json").read_text())
        except (OSError, ValueError):
            continue
        timing = doc.get("timing") if isinstance(doc, dict) else None
        value = timing.get("train_wall_s") if isinstance(timing, dict) else None
        if isinstance(value, int | float) and math.isfinite(value) and value > 0:
            return float(value)
    return None


def cell_medians(
    jobs: Sequence[Job], out: Path, collected: Path | None = None
) -> dict[Path, float]:
    """The median training seconds (:func:`train_wall_s`) of each cell's finished runs, by the
    cell's directory (a run's less the seed); a cell with none is absent."""
    walls: dict[Path, list[float]] = {}
    for job in jobs:
        wall = train_wall_s(job, out, collected)
        if wall is not None:
            walls.setdefault(job.run_dir.parent, []).append(wall)
    return {cell: statistics.median(values) for cell, values in walls.items()}


def status(jobs: Sequence[Job], out: Path, collected: Path | None = None) -> dict[str, int]:
    """Print a line per cell (its runs' directory under ``out`` less the seed) with its counts
    and its finished runs' median wall time, and return the totals by state
    (:func:`job_state`)."""
    cells: dict[Path, dict[str, int]] = {}
    totals: dict[str, int] = {}
    for job in jobs:
        state = job_state(job, out, collected)
        counts = cells.setdefault(job.run_dir.parent, {})
        counts[state] = counts.get(state, 0) + 1
        totals[state] = totals.get(state, 0) + 1
    medians = cell_medians(jobs, out, collected)
    names = {cell: str(cell.relative_to(out)) for cell in cells}
    width = max((len(name) for name in names.values()), default=0)
    for cell, counts in cells.items():
        text = ", ".join(f"{n} {state}" for state, n in sorted(counts.items()))
        if cell in medians:
            text += f" (median {medians[cell]:,.0f} s a run)"
        print(f"{names[cell]:<{width}}  {text}")
    summary = ", ".join(f"{n} {state}" for state, n in sorted(totals.items()))
    print(f"{len(jobs)} runs: {summary}")
    return totals


SMALL_FILES = ("results.json", "config.json", "episodes.csv")


def _write_new(target: Path, data: bytes) -> str:
    """Write ``data`` to ``target`` unless ``target`` exists: "copied", "same" (byte for byte)
    or "differs" (the file already there is kept: a committed result is never overwritten)."""
    if not target.exists():
        target.write_bytes(data)
        return "copied"
    return "same" if target.read_bytes() == data else "differs"


def _named_if_differing(target: Path, source: Path, outcomes: dict[str, str]) -> bool:
    """Whether any of :func:`_write_new`'s ``outcomes`` (file name: outcome) is "differs";
    those files are named on stdout."""
    names = [name for name, outcome in outcomes.items() if outcome == "differs"]
    if names:
        print(f"{target}: {', '.join(names)} differ from {source}'s; the copy there is kept")
    return bool(names)


def collect(out: Path, dest: Path) -> int:
    """Copy every finished run's small files from ``out`` into ``dest`` (same layout), and of
    every diverged run its config and the log lines that record the divergence.

    A file already in ``dest`` is left as it is; one that differs from the run's is named.

    :returns: how many runs differ from their copy in ``dest``.
    """
    new = same = diverged = 0
    differ: list[Path] = []
    for results in sorted(out.glob("**/results.json")):
        run_dir = results.parent
        target = collected_at(run_dir.relative_to(out), dest)
        target.mkdir(parents=True, exist_ok=True)
        outcomes = {
            name: _write_new(target / name, (run_dir / name).read_bytes())
            for name in SMALL_FILES
            if (run_dir / name).exists()
        }
        if _named_if_differing(target, run_dir, outcomes):
            differ.append(target)
        elif "copied" in outcomes.values():
            new += 1
        else:
            same += 1
    for log in sorted(out.glob("**/logs/inproc.log")):
        run_dir = log.parent.parent
        if not _diverged(run_dir):
            continue
        target = collected_at(run_dir.relative_to(out), dest)
        target.mkdir(parents=True, exist_ok=True)
        lines = [ln for ln in log.read_text(errors="replace").splitlines() if "diverged" in ln
                 or _STOPPED in ln]  # fmt: skip
        outcomes = {DIVERGED: _write_new(target / DIVERGED, ("\n".join(lines) + "\n").encode())}
        if (run_dir / "config.json").exists():
            config = (run_dir / "config.json").read_bytes()
            outcomes["config.json"] = _write_new(target / "config.json", config)
        if _named_if_differing(target, run_dir, outcomes):
            differ.append(target)
        diverged += 1
    print(
        f"runs collected into {dest}: {new} new, {same} already there, {diverged} diverged "
        "recorded" + (f", {len(differ)} differing from the copy there (kept)" if differ else "")
    )
    return len(differ)


def add_until(parser: argparse.ArgumentParser) -> None:
    """The ``--until`` flag of the drivers (:func:`run_jobs`)."""
    parser.add_argument(
        "--until", type=parse_until, default=None, metavar="TIME",
        help="start only runs expected to finish by TIME (HH:MM or an ISO date and time), each "
        "expected to take as long as its cell's finished runs (the slowest cell's if it has "
        "none); those running are left to finish",
    )  # fmt: skip


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("what", choices=("search", "choose", "benchmark", "collect", "status"))
    parser.add_argument("--out", type=Path, default=Path("runs/benchmark"))
    parser.add_argument("--dest", type=Path, default=Path("results/benchmark"))
    parser.add_argument("--seeds", type=int, default=10)
    parser.add_argument("--jobs", type=int, default=2)
    parser.add_argument(
        "--only", default="", help="comma-separated arms (and 'references') to run; default all"
    )
    add_until(parser)
    args = parser.parse_args()
    only = [name for name in args.only.split(",") if name]
    unknown = sorted(set(only) - {*ARMS, "references"})
    if unknown:
        parser.error(f"--only: unknown {', '.join(unknown)}; known: {', '.join(ARMS)}, references")
    out = args.out.resolve()
    if args.what == "collect":
        return 1 if collect(out, args.dest) else 0
    if args.what == "choose":
        choose(out, HERE / "chosen.json")
        return 0
    if args.what == "status":
        status(search_jobs(out) + benchmark_jobs(out, args.seeds, only), out, args.dest.resolve())
        return 0
    os.environ.setdefault("PYTHONUNBUFFERED", "1")
    jobs = search_jobs(out) if args.what == "search" else benchmark_jobs(out, args.seeds, only)
    waiting = unchosen(jobs) if args.what == "benchmark" else []
    if waiting:
        print(f"left for later (no setting chosen by the search yet: run.py choose): "
              f"{', '.join(waiting)}", flush=True)  # fmt: skip
        jobs = [j for j in jobs if j.preset not in waiting or "arms" not in j.run_dir.parts]
    return 1 if run_uncollected(jobs, out, args.dest.resolve(), args.jobs, args.until) else 0


if __name__ == "__main__":
    sys.exit(main())
