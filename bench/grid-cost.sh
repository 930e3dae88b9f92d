#!/usr/bin/env bash
# The paper grid's cost on this machine: a short RbRL-KL run of each of the
# six tasks at the paper's settings (the task files, n = 4, 128k steps:
# pre-training, the first four rounds and the iterations between them), one
# at a time, then bench/grid_cost.py on them. About 8 min on a 2-core
# machine; run it alone there. ALGOS="rbrl rbrl-kl" runs RbRL too. Build first:
#   cargo build --release -p mlrl -p mlrl-raters -p mlrl-learner -p mlrl-actors --bins
#   bench/grid-cost.sh [DIR] [--rounds-from RUN]   # DIR: target/bench-grid-cost
set -euo pipefail
root=$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)
dir=${1:-$root/target/bench-grid-cost}
shift || true
mkdir -p "$dir"
for task in cartpole-balance ball_in_cup-catch finger-spin cheetah-run walker-walk quadruped-walk; do
  for algo in ${ALGOS:-rbrl-kl}; do
    [ -f "$dir/$task-$algo/metrics.csv" ] && grep -q '"done"' "$dir/$task-$algo/status.json" 2>/dev/null && continue
    "$root/target/release/mlrl" -q train --config "$root/configs/$task.toml" \
      --set run.algorithm=$algo --set rating.classes=4 --set run.total_steps=128000 \
      --set eval.every_steps=64000 --run-dir "$dir/$task-$algo" --force
  done
done
python3 "$root/bench/grid_cost.py" "$dir" "$@"
