#!/bin/bash
# Reduced-scale search for the ER presets (docs/RESULTS.md, "Tuning"): 3 x 5,000 training steps,
# 500 evaluation steps, seed 1, over the paper's grid lr {1e-2, 1e-3} x buffer {10000, 30000}.
# Run from the repository root: experiments/search/run_er.sh; OUT (default runs/search) is where
# the runs go, CODE (default .) the source tree they run from (a frozen worktree keeps edits made
# meanwhile out of a running experiment). Resumable: finished variants are skipped.
set -euo pipefail
ROOT=$(pwd)
OUT=$(realpath -m "${OUT:-runs/search}")
PY="${PYTHON:-$ROOT/.venv/bin/python}"
cd "${CODE:-.}"
for preset in dqn-er ddqn-er; do
  for lr in 0.01 0.001; do
    for m in 10000 30000; do
      v=$OUT/$preset/lr$lr-M$m
      mkdir -p "$v"
      printf '[learner]\nlr = %s\nbuffer_size = %s\n' $lr $m > "$v/variant.toml"
      "$PY" -m trackshift sweep --presets $preset --seeds 1 --jobs 1 --out "$v" \
        --config "$v/variant.toml" --train-steps 5000 --eval-steps 500 --no-report --quiet
    done
  done
done
