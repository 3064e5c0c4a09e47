#!/bin/bash
# Reduced-scale search for the CL presets (docs/RESULTS.md, "Tuning"): 3 x 5,000 training steps,
# 500 evaluation steps, seed 1, over lr {1e-2, 1e-3} x memory {1000, 3000}, with the reference
# gradients once per environment step (GEM/A-GEM reference_period 3) and the NSR+ buffer
# re-scored every 8 steps ("fast"); plus one strict control per method (reference_period 1 /
# nsr_rescore_period 1) at lr 1e-2, M 1000. JOBS variants at once (default 2).
# Same OUT / CODE / PYTHON variables as run_er.sh. Resumable: finished variants are skipped.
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
for preset in dqn-agem dqn-gem dqn-nsr; do
  if [ $preset = dqn-nsr ]; then fast='nsr_rescore_period = 8\n'; strict='nsr_rescore_period = 1\n'
  else fast='reference_period = 3\n'; strict='reference_period = 1\n'; fi
  for lr in 0.01 0.001; do
    for m in 1000 3000; do
      throttle
      variant $preset "lr$lr-M$m-fast" "lr = $lr\nbuffer_size = $m\n$fast" &
    done
  done
  throttle
  variant $preset lr0.01-M1000-strict "lr = 0.01\nbuffer_size = 1000\n$strict" &
done
wait
