"""Training steps/s of ``trackshift up --transport inproc``: the three cores in one process.

The run is :class:`trackshift.run.inproc.InProcessRun`, the runner ``up --transport inproc``
uses, on the experiment bench/end_to_end.py gives ``trackshift up`` (``bench.up_run.config_toml``:
matrix off, no learning curve) with the same preset, seed and steps: the same cores and the
same learning, without codec, Zenoh or processes. Its rate divided into the end-to-end rate is
the cost of distribution.

Two rates are printed: ``steps_per_s``, the learner's steps over the wall time from the first
training frame to the schedule's end as this process sees the messages pass (the floors, which
the simulator core renders in ``prepare()`` before that, are left out and shown as
``startup_s``), and ``results_steps_per_s``, the ``results.json`` timing figure (the same span
as the evaluator's clock sees it). With the evaluator (``--eval on``, the default) the
evaluations of the sub-tasks' policies run inside that span, in the same thread, as they
would share the 2 cores end to end; ``--eval off`` trains only (no results.json), ``--eval
both`` runs both, the train-only figures under ``train_only``.

    .venv/bin/python bench/in_process.py --preset dqn-er --train-steps 3000
"""

from __future__ import annotations

import argparse
import json
import logging
import shutil
import sys
import tempfile
import time
import tomllib
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from bench.machine import load
from bench.up_run import UpSpec, config_toml
from protocol.keys import TRAIN_ENV
from protocol.messages import Frame, Message, SubtaskEvent
from services.common.config_file import check_document, checkpoint_every, merge
from trackshift.experiment import resolve_experiment
from trackshift.run.inproc import InProcessRun, Watch

LOG = logging.getLogger("bench.in_process")


@dataclass
class StreamClock:
    """Times the first training env's stream as it passes the runner (an ``InProcessRun``
    watch): its first frame, the schedule's end, the rewards of its steps."""

    t0: float | None = None
    cpu0: float = 0.0
    t1: float | None = None
    cpu1: float = 0.0
    steps: int = 0
    reward: float = 0.0

    def __call__(self, msg: Message) -> None:
        """Look at one message (called for each)."""
        if isinstance(msg, Frame):
            if msg.env != TRAIN_ENV:
                return
            if self.t0 is None:
                self.t0, self.cpu0 = time.perf_counter(), time.process_time()
            if not msg.first:
                self.steps += 1
                self.reward += msg.reward
        elif isinstance(msg, SubtaskEvent) and msg.kind == "schedule_done" and msg.env == TRAIN_ENV:
            self.t1, self.cpu1 = time.perf_counter(), time.process_time()


def document(
    preset: str,
    train_steps: int,
    seed: int = 1,
    overrides: dict[str, Any] | None = None,
    eval_steps: int = 500,
) -> dict[str, Any]:
    """The experiment bench/end_to_end.py runs with ``trackshift up`` for these arguments.

    :param preset: learner preset name.
    :param train_steps: steps of each sub-task of the paper schedule.
    :param seed: experiment seed.
    :param overrides: ``[learner]`` fields over the preset.
    :param eval_steps: evaluation steps per frozen policy.
    """
    # The file `up` is given, then what its flags set (the learner's fields as given: TOML is
    # only the file's spelling of them).
    spec = UpSpec(preset, train_steps, eval_steps, seed)
    flags = {"preset": preset, "seed": seed, "train_steps": train_steps, "eval_steps": eval_steps}
    extra = {"experiment": flags, "learner": dict(overrides or {})}
    return merge(tomllib.loads(config_toml(spec)), extra)


def run_experiment(
    doc: dict[str, Any],
    *,
    evaluate: bool = True,
    watch: Watch | None = None,
    before: Callable[[InProcessRun], None] | None = None,
) -> tuple[InProcessRun, dict[str, Any] | None]:
    """Run ``doc`` to its end in this process, in a temporary run directory (removed after).

    :param doc: an experiment document (as a config file holds it).
    :param evaluate: with the evaluator; False: train only.
    :param watch: sees every message of the run (see :data:`trackshift.run.inproc.Watch`).
    :param before: called with the run once its cores are made, before it starts (to
        instrument them).
    :returns: the finished run (its cores) and its ``results.json`` (None when train only).
    :raises ConfigError: the document is refused.
    :raises InProcessError: the run stopped short of its end (the log says why).
    """
    exp = resolve_experiment(check_document(doc))
    run_dir = Path(tempfile.mkdtemp(prefix="trackshift-inproc-"))
    try:
        every = checkpoint_every(exp.document)
        run = InProcessRun(exp, run_dir, every, LOG, evaluate=evaluate, watch=watch)
        if before is not None:
            before(run)
        path = run.run()
        results = json.loads(Path(path).read_text()) if path else None
    finally:
        shutil.rmtree(run_dir, ignore_errors=True)
    return run, results


def measure(doc: dict[str, Any], evaluate: bool) -> dict[str, Any]:
    """One in-process run of ``doc``: its rates, CPU time and reward.

    :param doc: the experiment.
    :param evaluate: with the evaluator (the results.json figures), or train only.
    """
    clock = StreamClock()
    t_start = time.perf_counter()
    run, results = run_experiment(doc, evaluate=evaluate, watch=clock)
    if clock.t0 is None or clock.t1 is None:
        raise RuntimeError("the run ended without its schedule's end")
    wall, cpu = clock.t1 - clock.t0, clock.cpu1 - clock.cpu0
    steps = run.learner.step
    out: dict[str, Any] = {
        "evaluate": evaluate,
        "train_steps": steps,
        "wall_s": round(wall, 3),
        "steps_per_s": round(steps / wall, 1),
        # The floors' renders and the cores' start, before the first training frame.
        "startup_s": round(clock.t0 - t_start, 3),
        # CPU time of this process: less sensitive than wall time to the machine's other load.
        "cpu_s": round(cpu, 3),
        "steps_per_cpu_s": round(steps / cpu, 1),
        "reward_per_step": round(clock.reward / max(clock.steps, 1), 4),
    }
    if results is not None:
        timing = results.get("timing", {})
        out["results_steps_per_s"] = round(timing.get("train_steps_per_s", 0.0), 1)
        out["results_timing"] = timing
    return out


def run(
    preset: str,
    train_steps: int,
    seed: int = 1,
    overrides: dict[str, Any] | None = None,
    eval_steps: int = 500,
    mode: str = "on",
) -> dict[str, Any]:
    """Train ``preset`` on the paper schedule with ``train_steps`` a sub-task, in process.

    :param preset: learner preset name.
    :param train_steps: steps of each of the three sub-tasks.
    :param seed: experiment seed (the same one ``trackshift up --seed`` takes).
    :param overrides: learner fields over the preset (a config file's ``[learner]`` table).
    :param eval_steps: evaluation steps per frozen policy.
    :param mode: ``on`` with the evaluator, ``off`` train only, ``both`` one run of each.
    :returns: the figures of :func:`measure`, the train-only run's under ``train_only`` when
        ``both``.
    """
    doc = document(preset, train_steps, seed, overrides, eval_steps)
    out: dict[str, Any] = {"preset": preset, "learner": dict(overrides or {}), "seed": seed}
    out["train_steps_per_subtask"] = train_steps
    out["load_before"] = load()
    out.update(measure(doc, evaluate=mode != "off"))
    if mode == "both":
        out["train_only"] = {"load_before": load(), **measure(doc, evaluate=False)}
    out["load_after"] = load()
    return out


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--preset", default="qtable")
    p.add_argument("--train-steps", type=int, default=3000, help="steps of each sub-task")
    p.add_argument("--eval-steps", type=int, default=500, help="steps per frozen policy")
    p.add_argument("--seed", type=int, default=1)
    p.add_argument(
        "--eval",
        choices=("on", "off", "both"),
        default="on",
        help="with the evaluator (on), train only (off), or both one after the other",
    )
    p.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="FIELD=VALUE",
        help="learner override, a TOML value (e.g. reference_period=3); repeatable",
    )
    args = p.parse_args(argv)
    overrides: dict[str, Any] = {}
    for item in args.set:
        name, sep, value = item.partition("=")
        if not sep:
            p.error(f"--set {item!r}: expected FIELD=VALUE")
        overrides[name.strip()] = tomllib.loads(f"v = {value}")["v"]
    result = run(args.preset, args.train_steps, args.seed, overrides, args.eval_steps, args.eval)
    print(json.dumps(result, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
