# GPU run 1: PID gain search (Table I PID rows) and a 2-seed RL probe.
source experiments/device/setup.sh
BALLBEAM_COMMAND="make tune-pid-gpu" timeout 330 python3 -m ballbeam_mjx tune-pid --preset gpu
cp experiments/results/table1.json experiments/results/pid_timeseries.png experiments/configs/pid_gains.json $OUT/
timeout 200 python3 -m ballbeam_mjx train --preset gpu --seeds 2 --steps 20000000 --run-dir /tmp/r1 --fresh
cp /tmp/r1/rl_full_learning_curve.png /tmp/r1/rl_timeseries.png $OUT/; cp /tmp/r1/table1.json $OUT/probe_table1.json
