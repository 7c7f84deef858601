# GPU run 3: the Table I RL row (5 seeds vmapped) and Table II (4 caps x 5 seeds vmapped).
source experiments/device/setup.sh
BALLBEAM_COMMAND="make train-gpu" timeout 160 python3 -m ballbeam_mjx train --preset gpu --fresh --write-results
cp experiments/results/table1.json experiments/results/rl_timeseries.png experiments/results/rl_full_learning_curve.png \
   experiments/results/policies/rl_full.msgpack experiments/results/policies/rl_full.json $OUT/
BALLBEAM_COMMAND="make ablation-gpu ARGS='--steps 10000000'" timeout 190 python3 -m ballbeam_mjx ablation --preset gpu --steps 10000000
cp experiments/results/table2.json experiments/results/ablation_timeseries.png $OUT/
