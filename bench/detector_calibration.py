"""Calibration (not a test): the shift detectors' defaults against a synthetic revisit-like
stream. Prints one JSON object per (detector, setting): the detection delays and false alarms.

The stream imitates what the learner sees over a revisit schedule A B A B (``--steps`` per
sub-task): per sub-task a context sets the image's mean luma (the track's look) and the reward's
level; at every switch the reward falls by ``--drop`` (the policy of the last context does badly
on the new one) and recovers exponentially as the agent learns (time constant ``--tau``). Both
carry AR(1) noise (the step-to-step correlation of a line-follower's frames). The thresholds of
``services/learner/detectors`` were chosen here, on seeds 100-104 (the tests use other streams),
each with a stationary stream of ``--null-steps`` (one context, seed + 1000): the smallest
threshold of the sweep with no false alarm on any of them, then one step of the sweep
further as a margin for streams noisier than this one (docs/METHODS.md, "Task-free
boundaries").

    .venv/bin/python bench/detector_calibration.py                  # the defaults
    .venv/bin/python bench/detector_calibration.py --sweep   # the sweep the defaults came from
    .venv/bin/python bench/detector_calibration.py --real qtable  # a real revisit run's stream

``--real PRESET`` trains PRESET in process over the ``revisit`` schedule (six sub-tasks of
10,000 steps, seed 1, no evaluation) with a detector that records the learner's stream and
never fires (so the agent's hooks run as with ``boundaries = "none"``), then runs each default
detector over that stream: a check on real data, not used to choose the defaults.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from services.learner.detectors import Detector, StepSignal, make_detector

LUMA = (120.0, 128.0)
"""Mean luma of contexts A and B (a track's look; 255 = white)."""
REWARD = (0.25, 0.2)
"""Reward level of contexts A and B once learned."""


def ar1(rng: np.random.Generator, n: int, phi: float, sd: float) -> np.ndarray:
    """An AR(1) series of marginal standard deviation ``sd``."""
    e = rng.normal(0.0, sd * np.sqrt(1 - phi * phi), n)
    out = np.empty(n)
    x = rng.normal(0.0, sd)
    for i in range(n):
        x = phi * x + e[i]
        out[i] = x
    return out


def calibration_stream(
    seed: int,
    steps: int = 30_000,
    drop: float = 0.3,
    tau: float = 3_000.0,
    contexts: tuple[int, ...] = (0, 1, 0, 1),
) -> tuple[list[StepSignal], list[int]]:
    """The revisit-like stream (A B A B by default) and its true change steps (1-based steps,
    as the learner's ``step`` after a transition); one context: a stationary stream after the
    first sub-task's recovery."""
    rng = np.random.default_rng(seed)
    n = steps * len(contexts)
    t = np.arange(n) % steps
    ctx = np.repeat(contexts, steps)
    level = np.asarray(REWARD)[ctx] - drop * np.exp(-t / tau)
    reward = level + ar1(rng, n, 0.9, 0.3)
    luma = np.asarray(LUMA)[ctx] + ar1(rng, n, 0.98, 4.0)
    loss = np.abs(ar1(rng, n, 0.5, 0.05)) + 0.1 * np.exp(-t / tau)
    signals = [
        StepSignal(float(r), float(ls), float(lu))
        for r, ls, lu in zip(reward, loss, luma, strict=True)
    ]
    return signals, [k * steps + 1 for k in range(1, len(contexts))]


def score(detected: list[int], true: list[int], horizon: int) -> dict[str, Any]:
    """Each true shift's delay (the first detection at or after it and before the next, within
    ``horizon`` steps; None: missed), and the other detections (false alarms)."""
    delays: list[int | None] = []
    used: set[int] = set()
    for i, s in enumerate(true):
        end = min(true[i + 1] if i + 1 < len(true) else 10**18, s + horizon)
        hit = next((d for d in detected if s <= d < end), None)
        delays.append(None if hit is None else hit - s)
        if hit is not None:
            used.add(hit)
    return {"delays": delays, "false_alarms": len([d for d in detected if d not in used])}


def run(
    name: str, values: dict[str, Any], seeds: list[int], steps: int, null_steps: int
) -> dict[str, Any]:
    """Per seed: the delays and false alarms on the switching stream, and the false alarms on a
    stationary one of ``null_steps`` (seed + 1000)."""
    out: dict[str, Any] = {"detector": name, **values, "seeds": []}
    for seed in seeds:
        signals, true = calibration_stream(seed, steps)
        d = make_detector(name, values)
        detected = [i + 1 for i, s in enumerate(signals) if d.update(s)]
        row = {"seed": seed, **score(detected, true, steps)}
        if null_steps:
            null, _ = calibration_stream(seed + 1000, null_steps, contexts=(0,))
            d = make_detector(name, values)
            row["stationary_false_alarms"] = sum(d.update(s) for s in null)
        out["seeds"].append(row)
    return out


class Recorder(Detector):
    """Keeps every signal, detects nothing."""

    name = "recorder"

    def __init__(self) -> None:
        super().__init__()
        self.signals: list[StepSignal] = []

    def update(self, signal: StepSignal) -> bool:
        self.signals.append(signal)
        return False


def real_stream(preset: str, seed: int = 1) -> tuple[list[StepSignal], list[int]]:
    """The learner's stream over a ``revisit`` run of ``preset`` and its true change steps."""
    from bench.in_process import run_experiment
    from services.common.schedule import REVISIT_SETTINGS, REVISIT_STEPS

    doc = {
        "experiment": {"run_id": "calibration", "preset": preset, "seed": seed,
                       "schedule": "revisit"},
        "learner": {"boundaries": "detected"},
    }  # fmt: skip
    recorder = Recorder()

    def before(run: Any) -> None:
        run.learner.detector = recorder

    run_experiment(doc, evaluate=False, before=before)
    n = 2 * len(REVISIT_SETTINGS)
    return recorder.signals, [k * REVISIT_STEPS + 1 for k in range(1, n)]


SWEEP: dict[str, tuple[str, list[float]]] = {
    "page-hinkley": ("ph_threshold", [4, 5, 6, 8, 10, 12, 15, 20]),
    "ks-image": ("ks_alpha", [1e-6, 1e-8, 1e-10, 1e-12, 1e-14]),
    "wasserstein": ("wd_threshold", [0.75, 1.0, 1.25, 1.5, 2.0]),
}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, nargs="+", default=[100, 101, 102, 103, 104])
    parser.add_argument("--steps", type=int, default=30_000, help="steps per sub-task")
    parser.add_argument("--null-steps", type=int, default=500_000,
                        help="steps of the stationary stream per seed (0: none)")  # fmt: skip
    parser.add_argument("--sweep", action="store_true", help="sweep each detector's threshold")
    parser.add_argument("--real", metavar="PRESET", help="a real revisit run's stream instead")
    args = parser.parse_args(argv)
    if args.real:
        signals, true = real_stream(args.real)
        for name in SWEEP:
            d = make_detector(name, {})
            detected = [i + 1 for i, s in enumerate(signals) if d.update(s)]
            row = {"detector": name, "preset": args.real, "true_steps": true,
                   "detected_steps": detected, **score(detected, true, len(signals))}  # fmt: skip
            print(json.dumps(row), flush=True)
        return 0
    for name, (key, values) in SWEEP.items():
        for value in values if args.sweep else [None]:
            settings = {} if value is None else {key: value}
            row = run(name, settings, args.seeds, args.steps, args.null_steps)
            print(json.dumps(row), flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
