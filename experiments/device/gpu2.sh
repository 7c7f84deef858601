# GPU run 2: the Table I RL row (5 seeds vmapped) and the benchmark.
source experiments/device/setup.sh
BALLBEAM_COMMAND="make train-gpu" timeout 300 python3 -m ballbeam_mjx train --preset gpu --fresh --write-results
cp experiments/results/table1.json experiments/results/rl_timeseries.png experiments/results/rl_full_learning_curve.png \
   experiments/results/policies/rl_full.msgpack experiments/results/policies/rl_full.json $OUT/
BALLBEAM_COMMAND="make bench-gpu" timeout 240 python3 -m ballbeam_mjx bench --preset gpu
cp experiments/results/bench_*.json $OUT/
