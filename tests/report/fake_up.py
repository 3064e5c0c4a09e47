"""A stand-in for ``trackshift up`` in sweep tests: ``fake_up.py TEMPLATE [--sleep] UP-ARGS...``.

Writes config.json, then: preset ``broken`` exits 3 with a message; ``--sleep`` waits for SIGINT
(recording its pid and the signal in the run directory) and exits 130; otherwise it writes
TEMPLATE (a results.json) with the preset, seed and run id filled in and exits 0.
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import sys
import time
from pathlib import Path


def main() -> int:
    template = Path(sys.argv[1])
    p = argparse.ArgumentParser()
    p.add_argument("--sleep", action="store_true")
    p.add_argument("--preset", required=True)
    p.add_argument("--seed", type=int, required=True)
    p.add_argument("--out", required=True)
    p.add_argument("--quiet", action="store_true")
    p.add_argument("--train-steps", type=int)
    p.add_argument("--eval-steps", type=int)
    args = p.parse_args(sys.argv[2:])
    run_dir = Path(args.out)
    run_dir.mkdir(parents=True, exist_ok=True)
    (run_dir / "config.json").write_text(json.dumps({"argv": sys.argv[2:]}))
    print(f"fake up: {args.preset} seed {args.seed}", flush=True)
    if args.preset == "broken":
        print("fake up: the learner failed (exit 1)", file=sys.stderr, flush=True)
        return 3
    if args.sleep:

        def on_sigint(_signum: int, _frame: object) -> None:
            (run_dir / "got-sigint").write_text(str(os.getpid()))
            sys.exit(130)

        signal.signal(signal.SIGINT, on_sigint)
        (run_dir / "started").write_text(str(os.getpid()))
        while True:
            time.sleep(0.05)
    doc = json.loads(template.read_text())
    doc.update(preset=args.preset, seed=args.seed, run_id=f"{args.preset}-s{args.seed}-fake")
    (run_dir / "results.json").write_text(json.dumps(doc))
    return 0


if __name__ == "__main__":
    sys.exit(main())
