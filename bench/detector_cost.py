"""The per-step cost of each shift detector (``[learner] boundaries = "detected"``): microseconds
per ``update`` on the calibration stream, against the learner step they are added to.

Each detector with its defaults is fed the same ``--steps`` signals of
``bench/detector_calibration.py``'s A B A B stream (its shifts make the detectors re-reference,
which a stationary stream would not), timed over the whole loop, best of ``--repeats``; the
luma the learner computes per step for the detectors (``mean_luma`` of a 5 x 100 x 3 frame) is
timed the same way.

    .venv/bin/python bench/detector_cost.py --steps 200000
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from bench.detector_calibration import calibration_stream
from bench.machine import describe, git_state, load
from services.learner.detectors import DETECTORS, StepSignal, make_detector, mean_luma


def time_detector(name: str, stream: list[StepSignal], repeats: int) -> dict[str, Any]:
    """Best-of-``repeats`` microseconds per update of detector ``name`` over ``stream``."""
    best = float("inf")
    fired = 0
    for _ in range(repeats):
        d = make_detector(name, {})
        t0 = time.perf_counter()
        fired = sum(d.update(s) for s in stream)
        best = min(best, time.perf_counter() - t0)
    return {"us_per_step": round(best / len(stream) * 1e6, 2), "detections": fired}


def time_luma(repeats: int, n: int = 20_000) -> float:
    """Best-of-``repeats`` microseconds of one ``mean_luma`` of a random frame."""
    rng = np.random.default_rng(0)
    frames = [rng.integers(0, 256, size=(5, 100, 3), dtype=np.uint8) for _ in range(64)]
    best = float("inf")
    for _ in range(repeats):
        t0 = time.perf_counter()
        for i in range(n):
            mean_luma(frames[i % 64])
        best = min(best, time.perf_counter() - t0)
    return round(best / n * 1e6, 2)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--steps", type=int, default=200_000, help="signals fed to each detector")
    parser.add_argument("--repeats", type=int, default=3, help="timed passes; the best is kept")
    args = parser.parse_args()
    if args.steps < 1 or args.repeats < 1:
        parser.error("--steps and --repeats must be >= 1")
    per_subtask = max(args.steps // 4, 1)
    stream, true = calibration_stream(100, per_subtask)
    stream = stream[: args.steps]
    doc: dict[str, Any] = {
        "machine": describe(),
        "git": git_state(),
        "steps": len(stream),
        "true_shifts": true,
        "load_before": load(),
        "mean_luma_us": time_luma(args.repeats),
        "detectors": {name: time_detector(name, stream, args.repeats) for name in DETECTORS},
    }
    doc["load_after"] = load()
    print(json.dumps(doc, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
