# The tuning runs of docs/reacher_hygipo.md, grouped as they were queued (from the project root;
# PYTHONPATH=python:examples/reacher). Each appends one line to tuning/results.jsonl.
set -e
export PYTHONPATH=python:examples/reacher
nice -n 5 .venv/bin/python examples/reacher/tune.py --tag base --seed 100 --real gym
P="nice -n 5 .venv/bin/python examples/reacher/tune.py"
L(){ echo "{\"start_correction\": false, \"output_regularization\": $1, \"step_regularization\": $2 $3}"; }
$P --tag m_base --real model
$P --tag m_eps0.01 --real model --learner "$(L 0.1 0.01)"
$P --tag m_eps0.001 --real model --learner "$(L 0.1 0.001)"
$P --tag m_tip10 --real model --tip-scale 10
$P --tag m_tip10_rate10 --real model --tip-scale 10 --rate-scale 10
$P --tag m_tip10_rate10_act0.3 --real model --tip-scale 10 --rate-scale 10 --action-scale 0.3
$P --tag m_act0.3 --real model --action-scale 0.3
$P --tag m_eps0.01_tr0.05 --real model --learner "$(L 0.1 0.01 ', "trust_region": {"initial_radius": 0.05, "max_radius": 0.2}')"
P="nice -n 5 .venv/bin/python examples/reacher/tune.py"
L(){ echo "{\"start_correction\": false, \"output_regularization\": $1, \"step_regularization\": $2 $3}"; }
S="--tip-scale 10 --rate-scale 10 --action-scale 0.3"
$P --tag m_S_w100 --real model $S --w-tip 100 --w-term 100
$P --tag m_S_b16 --real model $S --batch 16
$P --tag m_S_eps0.01 --real model $S --learner "$(L 0.1 0.01)"
$P --tag m_S_eps1 --real model $S --learner "$(L 0.1 1.0)"
$P --tag m_S_mu1 --real model $S --learner "$(L 1.0 0.1)"
$P --tag m_S_mu0 --real model $S --learner "$(L 0.0 0.1)"
$P --tag m_S_h16 --real model $S --hidden 16,16
$P --tag m_S_act0.1 --real model --tip-scale 10 --rate-scale 10 --action-scale 0.1
P="nice -n 5 .venv/bin/python examples/reacher/tune.py"
S="--tip-scale 10 --rate-scale 10 --action-scale 0.3"
$P --tag g_S_b4 --real gym $S
$P --tag g_S_b8 --real gym $S --batch 8 --updates 25
$P --tag g_S_b16 --real gym $S --batch 16 --updates 12
$P --tag m_S_b8_u25 --real model $S --batch 8 --updates 25
$P --tag m_S_b16_u12 --real model $S --batch 16 --updates 12
$P --tag g_base_b16 --real gym --batch 16 --updates 12
$P --tag m_S_b32_u50 --real model $S --batch 32 --updates 50
P="nice -n 5 .venv/bin/python examples/reacher/tune.py"
S="--tip-scale 10 --rate-scale 10 --action-scale 0.3"
for s in 100 101; do
$P --tag g_S_b10 --seed $s --real gym $S --batch 10 --updates 20
$P --tag g_S_b20 --seed $s --real gym $S --batch 20 --updates 10
done
$P --tag g_S_b20_d1g200 --seed 100 --real gym $S --batch 20 --updates 10 --damping 1 --gear 200
$P --tag g_S_b10_d1g200 --seed 100 --real gym $S --batch 10 --updates 20 --damping 1 --gear 200
$P --tag g_S_b4 --seed 101 --real gym $S
$P --tag base --seed 101 --real gym
P="nice -n 5 .venv/bin/python examples/reacher/tune.py"
S="--tip-scale 10 --rate-scale 10 --action-scale 0.3"
TR='{"start_correction": false, "output_regularization": 0.1, "step_regularization": 0.1, "trust_region": {"initial_radius": 0.05, "max_radius": 0.2}}'
for s in 100 101; do
$P --tag g_S_b20_tr0.2 --seed $s --real gym $S --batch 20 --updates 10 --learner "$TR"
done
P="nice -n 5 .venv/bin/python examples/reacher/tune.py"
S="--tip-scale 10 --rate-scale 10 --action-scale 0.3"
for s in 100 101; do
$P --tag g_S_b20_w30 --seed $s --real gym $S --batch 20 --updates 10 --w-tip 30 --w-term 30
done
P="nice -n 5 .venv/bin/python examples/reacher/tune.py"
S="--tip-scale 10 --rate-scale 10 --action-scale 0.3"
L(){ echo "{\"start_correction\": false, \"output_regularization\": $1, \"step_regularization\": $2 $3}"; }
TR=', "trust_region": {"initial_radius": 0.05, "max_radius": 0.2}'
for s in 100 101; do
$P --tag g_S_b20_tr0.2_w30 --seed $s --real gym $S --batch 20 --updates 10 --w-tip 30 --w-term 30 --learner "$(L 0.1 0.1 "$TR")"
$P --tag g_S_b20_mu0 --seed $s --real gym $S --batch 20 --updates 10 --learner "$(L 0.0 0.1)"
$P --tag g_S_b20_mu1 --seed $s --real gym $S --batch 20 --updates 10 --learner "$(L 1.0 0.1)"
$P --tag g_S_b20_eps0.01 --seed $s --real gym $S --batch 20 --updates 10 --learner "$(L 0.1 0.01)"
$P --tag g_S_b20_h64 --seed $s --real gym $S --batch 20 --updates 10 --hidden 64,64
done
$P --tag g_S_b20_d1g200 --seed 101 --real gym $S --batch 20 --updates 10 --damping 1 --gear 200
$P --tag m_S_b20_u10 --seed 100 --real model $S --batch 20 --updates 10
$P --tag m_S_b20_u50 --seed 100 --real model $S --batch 20 --updates 50
P="nice -n 5 .venv/bin/python examples/reacher/tune.py"
S="--tip-scale 10 --rate-scale 10 --action-scale 0.3"
L(){ echo "{\"start_correction\": false, \"output_regularization\": $1, \"step_regularization\": $2 $3}"; }
TR=', "trust_region": {"initial_radius": 0.05, "max_radius": 0.2}'
for s in 100 101; do
$P --tag g_S_b20_eps0.01_tr0.2 --seed $s --real gym $S --batch 20 --updates 10 --learner "$(L 0.1 0.01 "$TR")"
done
P="nice -n 5 .venv/bin/python examples/reacher/tune.py"
$P --tag g_S_b20_eps0.01_u50 --seed 100 --real gym --tip-scale 10 --rate-scale 10 --action-scale 0.3 --batch 20 --updates 50 --learner '{"start_correction": false, "output_regularization": 0.1, "step_regularization": 0.01}'
for s in 0 1 2; do $P --tag REPORTED_old_defaults --seed $s --real gym --test-count 50; done  # after the choice
.venv/bin/python examples/reacher/classical.py; .venv/bin/python examples/reacher/classical.py --gear 200 --damping 1
P="nice -n 5 .venv/bin/python examples/reacher/tune.py"
S="--tip-scale 10 --rate-scale 10 --action-scale 0.3"
L(){ echo "{\"start_correction\": false, \"output_regularization\": $1, \"step_regularization\": $2 $3}"; }
for s in 100 101; do
$P --tag g_S_b40_eps0.01 --seed $s --real gym $S --batch 40 --updates 5 --learner "$(L 0.1 0.01)"
done
P="nice -n 5 .venv/bin/python examples/reacher/tune.py"
S="--tip-scale 10 --rate-scale 10 --action-scale 0.3"
L(){ echo "{\"start_correction\": false, \"output_regularization\": $1, \"step_regularization\": $2 $3}"; }
for s in 100 101; do
$P --tag g_S_b10_eps0.01 --seed $s --real gym $S --batch 10 --updates 20 --learner "$(L 0.1 0.01)"
$P --tag g_S_b4_eps0.01 --seed $s --real gym $S --batch 4 --updates 50 --learner "$(L 0.1 0.01)"
done
