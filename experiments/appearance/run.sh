#!/bin/bash
# The comparison on the `appearance` schedule (docs/RESULTS.md "Scene shifts"): the deep
# presets named (default: all five) on the straight in three scenes (default, blue_grey,
# inverted), 50,000 training steps a phase and 5,000 evaluation steps per frozen policy, seeds
# 1-3, each with the setting the paper-scale search chose (experiments/paper-scale/<preset>.toml).
# Run from the repository root:
#     experiments/appearance/run.sh [preset ...]
# Same machinery and variables as experiments/paper-scale/run.sh (CODE, JOBS, PYTHON; OUT default
# runs/appearance); resumable. Then experiments/appearance/collect.sh.
set -euo pipefail
[ $# -gt 0 ] || set -- dqn-er ddqn-er dqn-gem dqn-agem dqn-nsr
# The schedule's own default is 30,000 steps a phase (docs/WORLD.md); the comparison runs 50,000,
# the paper's sub-task length.
OUT=${OUT:-runs/appearance} SCHEDULE=appearance TRAIN_STEPS=50000 exec "$(dirname "$0")/../paper-scale/run.sh" "$@"
