"""End-to-end lockstep steps/s of each preset over Zenoh, beside the same loop in one process.

For every preset: ``trackshift up`` (three processes, matrix off, no learning curve) and its
results.json timing, the services' peak memory, then :mod:`bench.in_process` (the same three
cores wired in one process, ``up --transport inproc``'s runner) on the same experiment: preset,
seed, steps and evaluations; ``ratio`` = end-to-end / in-process, both the results.json timing
figure (first training frame to the schedule's end; the floors are rendered before it in both).

    .venv/bin/python bench/end_to_end.py --presets qtable dqn-er --train-steps 2000

``--set FIELD=VALUE`` overrides a learner field in every run (both halves); each ``--compare
FIELD=VALUE`` runs every preset once more with that override on top, right after the plain run,
so that an option's effect is measured within one bench run (under the same machine load):

    .venv/bin/python bench/end_to_end.py --presets dqn-er --compare act_first=true
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tomllib
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from bench import in_process
from bench.machine import load
from bench.up_run import UpSpec, run_up
from services.learner.presets import PRESETS as LEARNER_PRESETS

PRESETS = tuple(LEARNER_PRESETS)


def one(
    preset: str,
    train_steps: int,
    eval_steps: int,
    seed: int = 1,
    learner: dict[str, Any] | None = None,
) -> dict[str, Any]:
    """End to end and in process for one preset; the ratio of their rates.

    :param learner: ``[learner]`` overrides of both runs.
    """
    learner = dict(learner or {})
    out: dict[str, Any] = {"preset": preset, "learner": learner, "load_before": load()}
    e2e = run_up(UpSpec(preset, train_steps, eval_steps, seed, learner=learner))
    out["end_to_end"] = e2e
    # A fresh process each time, as `up` starts fresh services: nothing an earlier preset
    # left in this one (cached floors, torch's state, memory) counts for the next.
    argv = [sys.executable, in_process.__file__, "--preset", preset, "--seed", str(seed)]
    argv += ["--train-steps", str(train_steps), "--eval-steps", str(eval_steps)]
    for name, value in learner.items():
        argv += ["--set", f"{name}={_toml(value)}"]
    proc = subprocess.run(
        argv,
        capture_output=True,
        text=True,
        check=False,
    )
    if proc.returncode != 0:
        out["in_process"] = {"error": proc.stderr[-2000:]}
        return out
    ip = json.loads(proc.stdout)
    out["in_process"] = ip
    rate = e2e.get("timing", {}).get("train_steps_per_s")
    if rate and ip.get("results_steps_per_s"):
        out["ratio"] = round(rate / ip["results_steps_per_s"], 3)
    out["load_after"] = load()
    return out


def run(
    presets: list[str],
    train_steps: int,
    eval_steps: int,
    seed: int = 1,
    learner: dict[str, Any] | None = None,
    compare: list[dict[str, Any]] | None = None,
) -> dict[str, Any]:
    """:func:`one` for each preset in turn, then for each of its ``compare`` variants.

    :param learner: ``[learner]`` overrides of every run.
    :param compare: extra overrides, one variant each, keyed "PRESET FIELD=VALUE" in the result.
    """
    base = dict(learner or {})
    results: dict[str, Any] = {}
    for p in presets:
        results[p] = one(p, train_steps, eval_steps, seed, base)
        for extra in compare or []:
            name = " ".join([p, *(f"{k}={_toml(v)}" for k, v in extra.items())])
            results[name] = one(p, train_steps, eval_steps, seed, {**base, **extra})
    return {
        "bench": "end_to_end",
        "train_steps_per_subtask": train_steps,
        "eval_steps_per_policy": eval_steps,
        "seed": seed,
        "learner": base,
        "presets": results,
    }


def _toml(value: Any) -> str:
    """A TOML scalar (what ``--set`` and a config file's ``[learner]`` table take)."""
    return json.dumps(value)  # true/false, numbers and quoted strings are the same in TOML


def _override(item: str) -> dict[str, Any]:
    """``FIELD=VALUE`` (a TOML value) as a one-entry mapping."""
    name, sep, value = item.partition("=")
    if not sep or not name.strip():
        raise argparse.ArgumentTypeError(f"{item!r}: expected FIELD=VALUE")
    try:
        return {name.strip(): tomllib.loads(f"v = {value}")["v"]}
    except tomllib.TOMLDecodeError as exc:
        raise argparse.ArgumentTypeError(f"{item!r}: the value is not TOML: {exc}") from exc


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--presets", nargs="+", default=list(PRESETS), choices=PRESETS)
    p.add_argument("--train-steps", type=int, default=2000, help="steps of each sub-task")
    p.add_argument("--eval-steps", type=int, default=500)
    p.add_argument("--seed", type=int, default=1)
    p.add_argument(
        "--set",
        type=_override,
        action="append",
        default=[],
        metavar="FIELD=VALUE",
        help="learner override of every run, a TOML value (e.g. act_first=true); repeatable",
    )
    p.add_argument(
        "--compare",
        type=_override,
        action="append",
        default=[],
        metavar="FIELD=VALUE",
        help="also run every preset with this learner override on top (after its plain run); "
        "repeatable, one variant each",
    )
    args = p.parse_args(argv)
    learner = {k: v for item in args.set for k, v in item.items()}
    doc = run(args.presets, args.train_steps, args.eval_steps, args.seed, learner, args.compare)
    print(json.dumps(doc, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
