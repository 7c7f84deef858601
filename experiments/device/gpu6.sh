# GPU run 6: make bench-gpu (defaults), then the same without the time-to-solve runs at
# solver caps 4/4 (the PERF.md candidate), tagged solver4.
source experiments/device/setup.sh
BALLBEAM_COMMAND="make bench-gpu" timeout 330 python3 -m ballbeam_mjx bench --preset gpu
BALLBEAM_COMMAND="make bench-gpu ARGS='--no-solve --tag solver4 --set physics.solver_iterations=4 --set physics.ls_iterations=4'" \
  timeout 150 python3 -m ballbeam_mjx bench --preset gpu --no-solve --tag solver4 \
  --set physics.solver_iterations=4 --set physics.ls_iterations=4
cp experiments/results/bench_*.json $OUT/
