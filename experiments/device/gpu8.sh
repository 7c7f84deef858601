# GPU run 8 (issue 6): make bench-gpu with its defaults, time to solve (1 and 5 seeds) included.
source experiments/device/setup.sh
copy_out_while_running 'experiments/results/bench_*.json'
BALLBEAM_COMMAND="make bench-gpu" timeout 570 python3 -m ballbeam_mjx bench --preset gpu
cp experiments/results/bench_*.json $OUT/
