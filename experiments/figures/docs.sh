#!/bin/bash
# Redraw the figures under docs/figures/ (docs/METRICS.md, docs/RESULTS.md). Run from the
# repository root:
#     experiments/figures/docs.sh
# - docs/figures/*.png: the tiny sweep of docs/METRICS.md ("An example from a real tiny run"),
#   run afresh into SWEEP (default /tmp/trackshift-docsweep; 4 min on 2 shared cores), then its
#   report; the numbers quoted beside the figures come from SWEEP/report/tables.md.
# - docs/figures/paper-scale/{score,matrix,actions}_*.png: the report of one committed run of
#   results/paper-scale/ (results.json and episodes.csv are all these figures read).
# deviation_dqn-er-s1.png is not redrawn here: it needs a run's traces/, which are not committed.
# It comes from a rerun of dqn-er seed 1 at the paper scale (about an hour beside other jobs on 2 cores):
#     trackshift up --transport inproc --preset dqn-er --seed 1 \
#       --config experiments/paper-scale/dqn-er.toml --set learner.snapshot_period=0 \
#       --set evaluator.curve_steps=1000 --out RUN --quiet
#     trackshift report RUN --out REPORT   # REPORT/figures/dqn-er/deviation_dqn-er-s1-*.png
# PYTHON (default .venv/bin/python) runs trackshift.
set -euo pipefail
PY="${PYTHON:-.venv/bin/python}"
SWEEP=${SWEEP:-/tmp/trackshift-docsweep}
DOCS=docs/figures
TMP=$(mktemp -d)
trap 'rm -rf "$TMP"' EXIT

# one figure of a one-run report: report_figure RUN_DIR GROUP FIGURE_GLOB DEST
report_figure() {
  [ -d "$TMP/$(basename "$1")-$2" ] ||
    "$PY" -m trackshift report "$1" --out "$TMP/$(basename "$1")-$2" >/dev/null
  cp "$TMP/$(basename "$1")-$2"/figures/"$2"/$3 "$4"
}

rm -rf "$SWEEP"
"$PY" -m trackshift sweep --presets qtable,dqn-er --seeds 1 --jobs 2 --train-steps 3000 \
  --eval-steps 500 --out "$SWEEP" --quiet
cp "$SWEEP"/report/figures/qtable/score_qtable-s1-*.png "$DOCS/score_qtable.png"
cp "$SWEEP"/report/figures/qtable/actions.png "$DOCS/actions_qtable.png"
cp "$SWEEP"/report/figures/dqn-er/deviation_dqn-er-s1-*.png "$DOCS/deviation_dqn-er.png"
cp "$SWEEP"/report/figures/dqn-er/matrix.png "$DOCS/matrix_dqn-er.png"

report_figure results/paper-scale/dqn-er/seed1 dqn-er 'score_*.png' "$DOCS/paper-scale/score_dqn-er-s1.png"
report_figure results/paper-scale/dqn-er/seed1 dqn-er matrix.png "$DOCS/paper-scale/matrix_dqn-er-s1.png"
report_figure results/paper-scale/dqn-er/seed1 dqn-er actions.png "$DOCS/paper-scale/actions_dqn-er-s1.png"
report_figure results/paper-scale/dqn-agem/seed2 dqn-agem 'score_*.png' "$DOCS/paper-scale/score_dqn-agem-s2.png"
echo "figures redrawn under $DOCS; the sweep's tables: $SWEEP/report/tables.md"
