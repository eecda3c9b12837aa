#!/bin/bash
# Runs the Reacher-v5 baseline queue one training at a time (2 shared cores), niced.
# Usage: docs/data/reacher/run_queue.sh "ppo 0 0,100,1000" "sac 0 0,100,1000" ...
# Each item: ALGO SEED EPISODES [LEARNING_STARTS]  -> docs/data/reacher/<variant>_seed<S>/
set -u
ROOT=$(cd "$(dirname "$0")/../../.." && pwd)
PY=${PY:-/work/main/.venv/bin/python}
D=$ROOT/docs/data/reacher
for item in "$@"; do
  set -- $item
  algo=$1 seed=$2 eps=$3 ls=${4:-}
  variant=$algo; extra=""
  if [ -n "$ls" ]; then variant=$algo-ls$ls; extra="--learning-starts $ls"; fi
  out=$D/${variant}_seed$seed
  echo "$(date -u +%FT%TZ) start $variant seed $seed episodes $eps" >> $D/logs/queue.log
  start=$(date +%s)
  PYTHONPATH=$ROOT/python OMP_NUM_THREADS=1 nice -n 10 $PY -m hygipo.reacher_baselines \
    --algo $algo --seed $seed --episodes $eps --out $out $extra > $D/logs/${variant}_seed$seed.log 2>&1
  rc=$?
  echo "$(date -u +%FT%TZ) end $variant seed $seed rc $rc wall $(( $(date +%s) - start )) s" >> $D/logs/queue.log
done
