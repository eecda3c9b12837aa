#!/usr/bin/env bash
# The paper's PPO comparison (Table I): SB3 PPO, Robust and Ideal, seeds 0–2, budgets of 100,
# 1000 and 10000 episodes, evaluated on HyGIPO trial s's 50 test waypoints. Hours of CPU time;
# resumable (rerun the same command). Every run first reaches 100 and 1000 samples, then 10000.
#   scripts/ppo_comparison.sh [OUT_DIR] [PRESET]   (default runs/ppo, faithful)
# PRESET tuned: the tuned preset of docs/baselines.md (use another OUT_DIR: a resume with other
# settings is refused). The same runs through Ray: scripts/table1_sweep.sh.
set -euo pipefail
here="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
out="${1:-$here/runs/ppo}"
preset="${2:-faithful}"
export OMP_NUM_THREADS=1 OPENBLAS_NUM_THREADS=1 MKL_NUM_THREADS=1
for budgets in 100,1000 100,1000,10000; do
  for seed in 0 1 2; do
    for variant in robust ideal; do
      "$here/.venv/bin/python" -m hygipo.ppo --variant "$variant" --seed "$seed" --out "$out" \
        --budgets "$budgets" --preset "$preset"
    done
  done
done
