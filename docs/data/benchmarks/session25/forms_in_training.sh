#!/bin/bash
# name config hidden extra-sets...
cd /work/main
run() { name=$1; cfg=$2; shift 2
  for form in dense low_rank; do
    out=/tmp/auto/$name.$form
    [ -f $out/done ] && continue
    rm -rf $out
    /usr/bin/time -f "%e s %M KB" -o /tmp/auto/$name.$form.time build/hygipo train --config configs/$cfg.json --out $out --no-plots --quiet --threads 2 --concurrent-trials 1 \
      --set experiment.trials=2 --set experiment.updates=6 --set learner.qp_form=$form "$@" > /tmp/auto/$name.$form.log 2>&1 && touch $out/done
  done
}
run sim64_b4h400 paper_sim --set 'policy.hidden_layers=[64,64]'
run hw64_b16h100 paper_hardware --set 'policy.hidden_layers=[64,64]'
run sim64_b1h400 paper_sim --set 'policy.hidden_layers=[64,64]' --set experiment.batch_size=1
run sim64_b4h100 paper_sim --set 'policy.hidden_layers=[64,64]' --set task.horizon=100
run sim32_b4h100 paper_sim --set task.horizon=100
run hw32_b4h100 paper_hardware --set experiment.batch_size=4 --set 'task.training_waypoints=[]'
run hw64_b4h100 paper_hardware --set 'policy.hidden_layers=[64,64]' --set experiment.batch_size=4 --set 'task.training_waypoints=[]'
run sim64_b2h400 paper_sim --set 'policy.hidden_layers=[64,64]' --set experiment.batch_size=2
echo ALLDONE
