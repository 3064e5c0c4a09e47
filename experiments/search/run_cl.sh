#!/bin/bash
# Reduced-scale search for the CL presets (docs/RESULTS.md, "Tuning"): 3 x 5,000 training steps,
# 500 evaluation steps, seed 1, over lr {1e-2, 1e-3} x memory {1000, 3000}, with the reference
# gradients once per environment step (GEM/A-GEM reference_period 3) and the NSR+ buffer
# re-scored every 8 steps ("fast"); plus one strict control per method (reference_period 1 /
# nsr_rescore_period 1) at lr 1e-2, M 1000. JOBS variants at once (default 2).
# Same OUT / CODE / PYTHON variables as run_er.sh. Resumable: finished variants are skipped.
# Ordered by what the paper-scale runs need first, so a search stopped part way has answered the
# most: lr 1e-2 at M 1,000 fast and strict per method (is the faster setting safe?), then M 3,000,
# then the lr 1e-3 cells (the ER search found lr 1e-3 three times worse for the same network).
set -euo pipefail
ROOT=$(pwd)
OUT=$(realpath -m "${OUT:-runs/search}")
PY="${PYTHON:-$ROOT/.venv/bin/python}"
cd "${CODE:-.}"
variant() {  # preset name [learner]-lines
  local preset=$1 name=$2 body=$3
  local v=$OUT/$preset/$name
  mkdir -p "$v"
  printf '[learner]\n%b' "$body" > "$v/variant.toml"
  "$PY" -m trackshift sweep --presets "$preset" --seeds 1 --jobs 1 --out "$v" \
    --config "$v/variant.toml" --train-steps 5000 --eval-steps 500 --no-report --quiet
}
throttle() { while [ "$(jobs -r | wc -l)" -ge "${JOBS:-2}" ]; do wait -n || true; done; }
speed() {  # preset mode -> the learner line of that mode
  if [ "$1" = dqn-nsr ]; then
    [ "$2" = fast ] && echo 'nsr_rescore_period = 8\n' || echo 'nsr_rescore_period = 1\n'
  else
    [ "$2" = fast ] && echo 'reference_period = 3\n' || echo 'reference_period = 1\n'
  fi
}
cell() {  # preset lr memory mode
  throttle
  variant "$1" "lr$2-M$3-$4" "lr = $2\nbuffer_size = $3\n$(speed "$1" "$4")" &
}
for preset in dqn-agem dqn-gem dqn-nsr; do
  cell $preset 0.01 1000 fast
  cell $preset 0.01 1000 strict
done
for preset in dqn-agem dqn-gem dqn-nsr; do cell $preset 0.01 3000 fast; done
for preset in dqn-agem dqn-gem dqn-nsr; do
  for m in 1000 3000; do cell $preset 0.001 $m fast; done
done
wait
