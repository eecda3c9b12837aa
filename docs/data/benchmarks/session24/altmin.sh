#!/bin/bash
# usage: altmin.sh REPS MODE bin... ; prints per-binary min and median of real_time and qp_solve_s
reps=$1; mode=$2; shift 2
flag=""; [ "$mode" = reused ] && flag="--reused-learner"
for b in "$@"; do
  $b/build/hygipo_bench --scaling $flag --benchmark_filter='BM_ScalingUpdate/128/4/100/' --benchmark_repetitions=$reps --benchmark_format=json 2>/dev/null > /tmp/altmin_$(basename $b).json
done
python3 - "$@" <<'PY'
import json,sys,os,statistics as st
for b in sys.argv[1:]:
    d=json.load(open('/tmp/altmin_%s.json'%os.path.basename(b)))
    runs=[x for x in d['benchmarks'] if x.get('run_type')=='iteration']
    t=[x['real_time'] for x in runs]; q=[x['qp_solve_s']*1e3 for x in runs]
    print("%-12s real min %.0f med %.0f | qp min %.0f med %.0f | iters %s" % (os.path.basename(b), min(t), st.median(t), min(q), st.median(q), sorted(set(int(x['qp_iter']) for x in runs))))
PY
