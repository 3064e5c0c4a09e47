#!/bin/bash
# The paper-scale study (docs/RESULTS.md): every preset named (default: all seven) at the
# paper's protocol (schedule paper, 3 x 50,000 training steps, 5,000 evaluation steps per frozen
# policy), seeds 1-3, each with the setting the reduced-scale search chose when this folder has a
# <preset>.toml for it. Run from the repository root:
#     experiments/paper-scale/run.sh [preset ...]
# OUT (default runs/paper-scale), CODE (default .), JOBS (runs at once per preset, default 1) and
# PYTHON as in experiments/search/run_er.sh; SCHEDULE (default: the config's, i.e. paper) and
# TRAIN_STEPS (default: the schedule's) name another schedule and its steps per sub-task, as
# experiments/appearance/run.sh does. Resumable: finished runs are skipped. Then
# experiments/paper-scale/collect.sh copies the small result files into results/paper-scale/ and
# rebuilds its report.
set -euo pipefail
ROOT=$(pwd)
HERE=$ROOT/experiments/paper-scale
OUT=$(realpath -m "${OUT:-runs/paper-scale}")
PY="${PYTHON:-$ROOT/.venv/bin/python}"
presets=("$@")
[ ${#presets[@]} -gt 0 ] || presets=(qtable qtable-speedy dqn-er ddqn-er dqn-gem dqn-agem dqn-nsr)
schedule_args=()
[ -n "${SCHEDULE:-}" ] && schedule_args=(--schedule "$SCHEDULE")
[ -n "${TRAIN_STEPS:-}" ] && schedule_args+=(--train-steps "$TRAIN_STEPS")
cd "${CODE:-.}"
for p in "${presets[@]}"; do
  config=()
  [ -f "$HERE/$p.toml" ] && config=(--config "$HERE/$p.toml")
  "$PY" -m trackshift sweep --presets "$p" --num-seeds 3 --jobs "${JOBS:-1}" --out "$OUT" \
    "${config[@]}" "${schedule_args[@]}" --no-report --quiet
done
