# Sourced at the start of every GPU-machine command (see README, "Reproducing on a GPU").
# The machine has jax 0.11.2 + CUDA but no mujoco/mjx/brax: install the carried wheels
# (../shared/device/fetch_wheels.sh puts them in .whl/) into .site, put the repo on the path.
python3 -m pip install -q --no-index --no-deps --no-compile --no-cache-dir --upgrade \
  --target .site .whl/*.whl && export PYTHONPATH=$PWD/.site:$PWD || exit 1
export PYTHONUNBUFFERED=1 JAX_COMPILATION_CACHE_DIR=/tmp/jax_cache
nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv,noheader
python3 -c "import jax, mujoco; print('jax', jax.__version__, jax.devices(), 'mujoco', mujoco.__version__)"
