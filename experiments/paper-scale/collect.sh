#!/bin/bash
# Copy each finished run's results.json, config.json and episodes.csv (the training episodes the
# report's hold steps come from) from OUT (default runs/paper-scale) into DEST/<preset>/seed<k>/
# (DEST default results/paper-scale; small files only: no recordings, checkpoints, traces), then
# regenerate DEST/report/ from everything there. Run from the repository root.
set -euo pipefail
OUT=${OUT:-runs/paper-scale}
DEST=${DEST:-results/paper-scale}
for r in "$OUT"/*/seed*/results.json; do
  [ -f "$r" ] || continue
  run=$(dirname "$r")
  to=$DEST/$(basename "$(dirname "$run")")/$(basename "$run")
  mkdir -p "$to"
  cp "$run/results.json" "$run/config.json" "$run/episodes.csv" "$to/"
done
"${PYTHON:-.venv/bin/python}" -m trackshift report "$DEST" --out "$DEST/report" --no-figures
