#!/usr/bin/env bash
# Issue 12: the fair baselines of Table I, fanned out through Ray (python -m hygipo.sweep).
#   1. PPO tuning grid on the tuning seeds 100, 101 (docs/data/grids/tuning_v2.json; made after
#      the snapshot RNG fix) and its table with the winner by the rule (python -m hygipo.report
#      --tuning); the winner is hygipo.ppo.PRESETS["tuned"] (set by hand, docs/baselines.md);
#   2. Table I jobs (docs/data/grids/table1.json): HyGIPO, perfect model, nominal-only,
#      classical P law (its tuned group is the superseded lr 1e-3 run, kept as a record);
#   3. tuned PPO on the table seeds 0-2 with the chosen preset (docs/data/grids/table1_v2.json);
#   4. the report (Table I, ratios, Fig. 3, learning curves of all methods).
# Finished jobs are skipped on rerun; PPO and HyGIPO jobs resume. Faithful PPO: scripts/ppo_comparison.sh.
#   scripts/table1_sweep.sh [--address RAY_ADDRESS]   (default: local Ray, one job at a time)
set -euo pipefail
here="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$here"
export OMP_NUM_THREADS=1 OPENBLAS_NUM_THREADS=1 MKL_NUM_THREADS=1
py="${PYTHON:-$here/.venv/bin/python}"
ray_args=(--num-cpus 1 --nice 10)
[ "${1:-}" = "--address" ] && ray_args=(--address "$2" --nice 10)
"$py" -m hygipo.sweep --grid docs/data/grids/tuning_v2.json --out docs/data/sweeps/tuning_v2 "${ray_args[@]}"
"$py" -m hygipo.report --tuning docs/data/sweeps/tuning_v2
"$py" -m hygipo.sweep --grid docs/data/grids/table1.json --out docs/data/sweeps/table1 "${ray_args[@]}"
"$py" -m hygipo.sweep --grid docs/data/grids/table1_v2.json --out docs/data/sweeps/table1_v2 "${ray_args[@]}"
"$py" -m hygipo.report --ppo docs/data/ppo --ppo-tuned docs/data/sweeps/table1_v2 \
  --hygipo-summary docs/data/sweeps/table1/hygipo-seed0/run/summary.json \
  --hygipo-policy docs/data/sweeps/table1/hygipo-seed0/run/trial_0/final_policy.json \
  --perfect-summary docs/data/sweeps/table1/perfect_model-seed0/run/summary.json \
  --classical docs/data/sweeps/table1/classical/result.json \
  --nominal-only docs/data/sweeps/table1/nominal_only-updates50/result.json --out docs
