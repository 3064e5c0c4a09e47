"""The task-free comparison (docs/RESULTS.md, "Continual learning without announced sub-tasks").

Each continual-learning arm of the benchmark (experiments/benchmark/run.py, with the settings its
search chose) trains with its learner told the sub-tasks (``announced``), finding them itself
(``detected``: the ``wasserstein`` detector at its calibrated defaults) or never resetting
anything (``none``), on the benchmark's ``revisit`` schedule and on ``appearance`` (the straight
in three scenes, 30,000 steps a phase), with the benchmark's evaluation, seeds 1-5. The
``announced`` arms on ``revisit`` are the benchmark's own runs (the same experiment), so they
are not run again here. Run from the repository root, in a frozen worktree::

    .venv/bin/python experiments/task-free/run.py run        # every run not finished yet
    .venv/bin/python experiments/task-free/run.py collect    # small files into results/
    .venv/bin/python experiments/task-free/run.py summary    # the comparison's table
    .venv/bin/python experiments/task-free/run.py status     # what is finished, what is left

``--out`` (default runs/task-free) holds the run directories as
``<schedule>/<boundaries>/<arm>/seed<k>``; ``--jobs`` runs at once (default 2); ``--until TIME``
starts only the runs expected to finish by then (the benchmark driver's flag). Resumable as the
benchmark's driver is: a finished run is skipped (in ``--out`` or collected into ``--dest``), a
partial one resumes. An arm whose setting the benchmark's search has not chosen yet
(experiments/benchmark/chosen.json) is left for later, and said so.
"""

from __future__ import annotations

import argparse
import importlib.util
import os
import sys
from pathlib import Path
from types import ModuleType
from typing import Any

HERE = Path(__file__).resolve().parent
BENCHMARK_DIR = HERE.parent / "benchmark"


def _benchmark() -> ModuleType:
    """The benchmark's driver, for its arms, evaluation, job runner and collector."""
    sys.path.insert(0, str(BENCHMARK_DIR))  # its own imports (toml_text)
    spec = importlib.util.spec_from_file_location("benchmark_run", BENCHMARK_DIR / "run.py")
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module  # its dataclasses look their module up
    spec.loader.exec_module(module)
    return module


bench = _benchmark()

CL_ARMS = ("er-agem", "er-gem", "dqn-ewc", "dqn-gem", "dqn-agem", "dqn-nsr")
"""The benchmark's continual-learning arms (its baselines dqn-online and dqn-er have no
method hooks for a boundary to drive, only the epsilon reset)."""
MODES = ("announced", "detected", "none")
"""The comparison's boundary modes (the default of ``--modes``)."""
EXTRA_MODES = ("recognised",)
"""Modes ``--modes`` may add: ``recognised`` is ``detected`` with ``recognise = true``
(docs/METHODS.md, "Recognising a revisited setting")."""
SCHEDULES = ("revisit", "appearance")
SEEDS = 5
DETECTOR = "wasserstein"
"""The detector of the ``detected`` arms, chosen on the calibration stream alone
(docs/METHODS.md, "How the defaults were chosen"): it and ``ks-image`` found all 15 switches
with no false alarm, ``wasserstein`` about 1,100 steps sooner (median 1,399 against 2,499);
``page-hinkley`` missed 2."""
BENCHMARK_ANNOUNCED = "revisit", "announced"
"""The runs the benchmark already has: its arms, seeds 1-5."""


def boundaries(mode: str) -> dict[str, Any]:
    """The learner fields of a boundary mode."""
    if mode == "detected":
        return {"boundaries": "detected", "detector": DETECTOR}
    if mode == "recognised":
        return {"boundaries": "detected", "detector": DETECTOR, "recognise": True}
    return {"boundaries": mode}


def experiment_config(schedule: str, arm: str, mode: str) -> str:
    """An arm's experiment file: the benchmark's evaluation and the arm's chosen setting, on
    ``schedule``, with ``mode``'s boundaries."""
    return str(bench.schedule_config(schedule, {**bench.chosen(arm), **boundaries(mode)}))


def unchosen(arms: tuple[str, ...] = CL_ARMS) -> list[str]:
    """The searched arms without a chosen setting yet."""
    return bench.unchosen_arms(arms)


def jobs(out: Path, seeds: int = SEEDS, modes: tuple[str, ...] = MODES) -> list[Any]:
    """Every run of the comparison not the benchmark's, seed by seed across arms, schedules and
    ``modes``; arms whose setting is not chosen yet are left out."""
    waiting = set(unchosen())
    found = []
    for seed in range(1, seeds + 1):
        for schedule in SCHEDULES:
            for mode in modes:
                if (schedule, mode) == BENCHMARK_ANNOUNCED:
                    continue
                for arm in CL_ARMS:
                    if arm in waiting:
                        continue
                    run_dir = out / schedule / mode / arm / f"seed{seed}"
                    config = experiment_config(schedule, arm, mode)
                    found.append(bench.Job(run_dir, arm, seed, config))
    return found


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("what", choices=("run", "collect", "summary", "status"))
    parser.add_argument("--out", type=Path, default=Path("runs/task-free"))
    parser.add_argument("--dest", type=Path, default=Path("results/task-free"))
    parser.add_argument(
        "--benchmark", type=Path, default=Path("results/benchmark"),
        help="the benchmark's collected results (its announced revisit arms)",
    )  # fmt: skip
    parser.add_argument("--seeds", type=int, default=SEEDS)
    parser.add_argument("--jobs", type=int, default=2)
    parser.add_argument(
        "--modes", default=",".join(MODES),
        help=f"comma-separated boundary modes (default {','.join(MODES)}; also "
        f"{', '.join(EXTRA_MODES)})",
    )  # fmt: skip
    bench.add_until(parser)
    args = parser.parse_args()
    modes = tuple(m for m in args.modes.split(",") if m)
    unknown = sorted(set(modes) - {*MODES, *EXTRA_MODES})
    if unknown or "announced" not in modes:
        parser.error(f"--modes: {', '.join(unknown) or 'announced (the baseline) missing'}; "
                     f"known: {', '.join(MODES + EXTRA_MODES)}")  # fmt: skip
    if args.seeds < 1:
        parser.error("--seeds: at least 1")
    if args.jobs < 1:
        parser.error("--jobs: at least 1")
    out = args.out.resolve()
    if args.what == "collect":
        return 1 if bench.collect(out, args.dest) else 0
    if args.what == "summary":
        from summary import print_summary

        return print_summary(args.dest, args.benchmark, CL_ARMS, SCHEDULES, modes, args.seeds)
    waiting = unchosen()
    if args.what == "status":
        bench.status(jobs(out, args.seeds, modes), out, args.dest.resolve())
        if waiting:
            print(f"not listed (no setting chosen yet): {', '.join(waiting)}")
        return 0
    if waiting:
        print(f"left for later (no setting chosen by the benchmark's search yet): "
              f"{', '.join(waiting)}", flush=True)  # fmt: skip
    os.environ.setdefault("PYTHONUNBUFFERED", "1")
    todo = jobs(out, args.seeds, modes)
    return 1 if bench.run_uncollected(todo, out, args.dest.resolve(), args.jobs, args.until) else 0


if __name__ == "__main__":
    sys.exit(main())
