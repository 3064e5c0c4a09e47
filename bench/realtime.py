"""Realtime clock quality: a short ``trackshift up --realtime`` run at 5 Hz.

Reports the simulator's tick rate and tick lateness (p50/p99) and the commands that missed or came
late (RUN/stats/simulator.json ``realtime``). A realtime run lasts steps / 5 s of wall time.

    .venv/bin/python bench/realtime.py [--train-steps 50]
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from bench.machine import load
from bench.up_run import UpSpec, run_up
from protocol.actions import CONTROL_PERIOD

TARGET_HZ = 1.0 / CONTROL_PERIOD


def run(train_steps: int, eval_steps: int, preset: str = "qtable") -> dict[str, Any]:
    """One realtime run; the simulator's clock figures and their distance from 5 Hz."""
    out: dict[str, Any] = {"bench": "realtime", "load_before": load()}
    up = run_up(UpSpec(preset, train_steps, eval_steps, realtime=True))
    out["up"] = up
    rt = up.get("services", {}).get("simulator", {}).get("realtime", {})
    out["clock"] = rt
    if "rate_hz" in rt:
        out["rate_error_pct"] = round(100.0 * abs(rt["rate_hz"] - TARGET_HZ) / TARGET_HZ, 3)
        out["lateness_p50_ms"] = round(1e3 * rt["lateness_p50_s"], 3)
        out["lateness_p99_ms"] = round(1e3 * rt["lateness_p99_s"], 3)
    out["load_after"] = load()
    return out


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--train-steps", type=int, default=50, help="steps of each sub-task")
    p.add_argument("--eval-steps", type=int, default=10)
    p.add_argument("--preset", default="qtable")
    args = p.parse_args(argv)
    print(json.dumps(run(args.train_steps, args.eval_steps, args.preset), indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
