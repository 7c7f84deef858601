# GPU run 10 (issue 6): time to solve (1 and 5 seeds) with solver caps 4/4. gpu9 on an H100
# spent 110 of its 156 s in the per-call 1000-episode evaluation, which the caps made 2.9x
# faster on an H200; PERF.md predicts about 70 s for one seed (target 60 s).
# Writes bench_<device>_solve_solver4.json; about 3 minutes.
source experiments/device/setup.sh
copy_out_while_running 'experiments/results/bench_*_solve_solver4.json'
BALLBEAM_COMMAND="make bench-gpu ARGS='--solve-only --tag solve_solver4 --set physics.solver_iterations=4 --set physics.ls_iterations=4'" \
  timeout 540 python3 -m ballbeam_mjx bench --preset gpu --solve-only --tag solve_solver4 \
  --set physics.solver_iterations=4 --set physics.ls_iterations=4
cp experiments/results/bench_*_solve_solver4.json $OUT/
