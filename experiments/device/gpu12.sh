# GPU run 12 (issue 6): time to solve (caps 4/4, 1 and 5 seeds) with both changes gpu11
# measured apart: the evaluator compiled beside the first training call (--overlap-compile
# on) and XLA command buffers for loops (+WHILE,+CONDITIONAL: the evaluation alone 1.34 ->
# 1.17 s on an H100 in gpu11). Writes bench_<device>_solve_solver4_overlap_while.json; ~3 min.
source experiments/device/setup.sh
unset JAX_COMPILATION_CACHE_DIR  # a fresh start's compile, as the target counts
copy_out_while_running 'experiments/results/bench_*_solve_solver4_overlap_while.json'
export XLA_FLAGS=--xla_gpu_enable_command_buffer=+WHILE,+CONDITIONAL
ARGS="--solve-only --overlap-compile on --tag solve_solver4_overlap_while"
CAPS="--set physics.solver_iterations=4 --set physics.ls_iterations=4"
BALLBEAM_COMMAND="XLA_FLAGS=$XLA_FLAGS make bench-gpu ARGS='$ARGS $CAPS'" \
  timeout 540 python3 -m ballbeam_mjx bench --preset gpu $ARGS $CAPS
cp experiments/results/bench_*_solve_solver4_overlap_while.json $OUT/
