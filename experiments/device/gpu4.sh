# GPU run 4: the Table I RL row alone (5 seeds vmapped), sized to the device time left.
source experiments/device/setup.sh
BALLBEAM_COMMAND="make train-gpu" timeout 300 python3 -m ballbeam_mjx train --preset gpu --fresh --write-results
cp experiments/results/table1.json experiments/results/rl_timeseries.png experiments/results/rl_full_learning_curve.png \
   experiments/results/policies/rl_full.msgpack experiments/results/policies/rl_full.json $OUT/
