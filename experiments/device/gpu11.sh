# GPU run 11 (issue 6), caps 4/4 throughout; about 8 minutes.
# (a) The 1000-episode x 10 s evaluation alone under three XLA command-buffer settings:
#     XLA's defaults, +WHILE,+CONDITIONAL (loops recorded as CUDA graphs: fewer launches
#     for the latency-bound evaluation), and command buffers off.
# (b) Time to solve as gpu10 measured it (the evaluator compiles at the first evaluation),
#     the baseline on this card in this call.
# (c) The same with the evaluator compiled beside the first training call (--overlap-compile
#     on; the default on a GPU since this run's commit).
# No persistent compilation cache: the time to solve counts a fresh start's compile.
source experiments/device/setup.sh
unset JAX_COMPILATION_CACHE_DIR
copy_out_while_running 'experiments/results/bench_*solver4_*.json'
CAPS="--set physics.solver_iterations=4 --set physics.ls_iterations=4"
declare -A FLAGS=([default]="" [while]="--xla_gpu_enable_command_buffer=+WHILE,+CONDITIONAL"
                  [off]="--xla_gpu_enable_command_buffer=")
bench() {  # bench NAME TIMEOUT ARGS...: one bench under FLAGS[NAME]
  local name=$1 limit=$2; shift 2
  local pre=""; [ -n "${FLAGS[$name]}" ] && pre="XLA_FLAGS=${FLAGS[$name]} "
  (if [ -n "${FLAGS[$name]}" ]; then export XLA_FLAGS="${FLAGS[$name]}"; else unset XLA_FLAGS; fi
   BALLBEAM_COMMAND="${pre}make bench-gpu ARGS='$* $CAPS'" \
     timeout "$limit" python3 -m ballbeam_mjx bench --preset gpu "$@" $CAPS) \
    || echo "bench $name $* ended with status $?"
}
for name in default while off; do
  echo "== evaluation alone, command buffers: $name"
  bench $name 90 --eval-only --tag eval_solver4_$name
done
echo "== time to solve, evaluator compiled at the first evaluation (as gpu10)"
bench default 230 --solve-only --overlap-compile off --tag solve_solver4_serial
echo "== time to solve, evaluator compiled beside the first training call"
bench default $((578 - SECONDS)) --solve-only --overlap-compile on --tag solve_solver4_overlap
cp experiments/results/bench_*solver4_*.json $OUT/
python3 - <<'PY'
import glob, json
for p in sorted(glob.glob("experiments/results/bench_*solver4_*.json")):
    d = json.load(open(p))
    f = lambda k: "-" if d.get(k) is None else f"{d[k]:.2f}"
    print(f"{p.split('/')[-1]:<48} eval_s {f('eval_s'):>5}  solve 1 seed {f('time_to_solve_s'):>6}"
          f"  5 seeds {f('time_to_solve_5_seeds_s'):>6}")
PY
