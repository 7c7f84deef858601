# GPU run 9 (issue 6), the short form of gpu8: only the time-to-solve runs (1 and 5 seeds,
# defaults), for a slot too short for the whole bench; the throughput rows are in
# bench_nvidia_h200_solver4.json and experiments/logs/gpu6_bench.log. Writes bench_<device>_solve.json.
source experiments/device/setup.sh
copy_out_while_running 'experiments/results/bench_*_solve.json'
BALLBEAM_COMMAND="make bench-gpu ARGS=--solve-only" timeout 540 python3 -m ballbeam_mjx bench --preset gpu --solve-only
cp experiments/results/bench_*_solve.json $OUT/
