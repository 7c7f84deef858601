# Sourced by experiments/device/run.sh on the GPU machine (docs/gpu.md).
# The machine has jax 0.11.2 + CUDA but no mujoco/mjx/brax: install the carried wheels
# (experiments/device/fetch_wheels.sh puts them in .whl/) into .site, put the repo on the path.
# Once per machine: a second run.sh in the same command finds them installed.
[ -d .site/mujoco ] || python3 -m pip install -q --no-index --no-deps --no-compile \
  --no-cache-dir --upgrade --target .site .whl/*.whl || exit 1
export PYTHONPATH=$PWD/.site:$PWD
# The compilation and program caches in the tree (git ignores .cache/), as the Makefile's.
export PYTHONUNBUFFERED=1 JAX_COMPILATION_CACHE_DIR=$PWD/.cache/jax \
  BALLBEAM_PROGRAM_CACHE_DIR=$PWD/.cache/programs
nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv,noheader
python3 -c "import jax, mujoco; print('jax', jax.__version__, jax.devices(), 'mujoco', mujoco.__version__)"
# The tested package set, as run here (brought back by run.sh beside the results).
python3 experiments/device/freeze.py > requirements-gpu.lock
