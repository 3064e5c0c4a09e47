#!/bin/bash
# Copy the finished appearance runs (OUT, default runs/appearance) into results/appearance/ and
# regenerate results/appearance/report/. Run from the repository root.
set -euo pipefail
OUT=${OUT:-runs/appearance} DEST=results/appearance exec "$(dirname "$0")/../paper-scale/collect.sh"
