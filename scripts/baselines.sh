#!/usr/bin/env bash
# The hexapod result of issue #5 in one go: distributed A3C (one worker per leg) against the
# two centralized baselines (729 joint actions; 6 factored heads), 500 episodes each, same
# seed, deterministic; then one chart per metric with the three runs on it.
#   scripts/baselines.sh [SEED] [OUT_DIR]      (default: 1, runs/baselines)
# Writes OUT_DIR/{distributed,joint729,factored}/ (metrics.csv, checkpoint/) and
# OUT_DIR/{eval_success,reward_mean,ticks}.svg.
set -euo pipefail
cd "$(dirname "$0")/.."
seed=${1:-1}
out=${2:-runs/baselines}
cargo build --release -q
bin=target/release/ganglion
mkdir -p "$out"
"$bin" train hexapod --episodes 500 --seed "$seed" --deterministic --run-dir "$out/distributed" --quiet
for c in joint729 factored; do
  "$bin" train hexapod --centralized "$c" --episodes 500 --seed "$seed" --deterministic --run-dir "$out/$c" --quiet
done
"$bin" plot "$out/distributed" "$out/joint729" "$out/factored" --columns eval_success,reward_mean,ticks --smooth 10 --out "$out"
echo "plots in $out"
