# ballbeam-mjx. Every target installs first if needed (.venv from pyproject.toml).
# GPU targets (train-gpu, tune-pid-gpu, bench) are run on the GPU machine through the
# device tool with PYTHONPATH set instead of the venv; see README "Reproducing on a GPU".

PYTHON ?= $(shell command -v python3.11 || command -v python3)
VENV := .venv
PY := $(VENV)/bin/python
ARGS ?=
# A persistent XLA compilation cache: the second run of anything compiles far less.
export JAX_COMPILATION_CACHE_DIR ?= $(CURDIR)/.cache/jax
export PYTHONUNBUFFERED := 1

.PHONY: install test train train-gpu eval tune-pid tune-pid-gpu ablation ablation-gpu ablation-smoke \
	lqr obs-ablation obs-ablation-gpu robustness robustness-full robustness-gpu notebook report bench bench-gpu \
	video gl clean

install: $(VENV)/.installed

$(VENV)/.installed: pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	$(PY) -m pip install -q -e ".[test]"
	@$(PY) -c "from ballbeam_mjx import render; render.check_gl()" 2>/dev/null || $(MAKE) --no-print-directory gl
	touch $@

# Headless rendering (make video, tests/test_render.py) needs EGL: Mesa's, with its software
# driver on a machine without a GPU. Installed from Debian only when no GL context can be made.
GL_PACKAGES := libegl1 libgl1-mesa-dri
gl:
	@if [ "$$(id -u)" = 0 ] && command -v apt-get >/dev/null; then \
	  echo "installing headless OpenGL (EGL): $(GL_PACKAGES)"; \
	  (apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq \
	    --no-install-recommends $(GL_PACKAGES)) >.apt-gl.log 2>&1 || { cat .apt-gl.log; exit 1; }; \
	  rm -f .apt-gl.log; \
	else echo "warning: no headless OpenGL: rendering needs apt-get install $(GL_PACKAGES)"; fi

# Two worker processes, one test file each at a time: most of the suite is single-threaded
# XLA compiles, so two overlap on 2 cores (about 9 instead of 14 minutes on a clean clone).
TEST_WORKERS ?= 2
test: install
	$(PY) -m pytest -q -n $(TEST_WORKERS) --dist loadfile tests $(ARGS)

# The main job: CPU-sized by default (minutes on 2 cores), GPU preset when a GPU is present.
# Starts over unless ARGS has --resume (make train ARGS=--resume continues an interrupted run).
train: install
	BALLBEAM_COMMAND="make train" $(PY) -m ballbeam_mjx train $(if $(findstring --resume,$(ARGS)),,--fresh) $(ARGS)

# The committed Table I RL row: 5 seeds vmapped on one GPU.
train-gpu:
	BALLBEAM_COMMAND="make train-gpu" python3 -m ballbeam_mjx train --preset gpu --fresh --write-results $(ARGS)

eval: install
	BALLBEAM_COMMAND="make eval" $(PY) -m ballbeam_mjx eval $(ARGS)

tune-pid: install
	BALLBEAM_COMMAND="make tune-pid" $(PY) -m ballbeam_mjx tune-pid $(ARGS)

tune-pid-gpu:
	BALLBEAM_COMMAND="make tune-pid-gpu" python3 -m ballbeam_mjx tune-pid --preset gpu $(ARGS)

# Table II (H1-H3). H=H1|H2|H3 runs the subset that tests that hypothesis (ablation.py).
H ?= all
ablation-gpu:
	BALLBEAM_COMMAND="make ablation-gpu H=$(H)" python3 -m ballbeam_mjx ablation --preset gpu --hypothesis $(H) $(ARGS)

ablation: install
	BALLBEAM_COMMAND="make ablation H=$(H)" $(PY) -m ballbeam_mjx ablation --hypothesis $(H) $(ARGS)

# The whole ablation pipeline on the CPU with tiny budgets (also run by the tests).
ablation-smoke: install
	$(PY) -m ballbeam_mjx ablation --preset smoke --episodes 8 --out-dir runs/ablation_smoke $(ARGS)

# Beyond the paper (issue 5). LQR on the full observation: CPU is enough (rows in table3.json).
lqr: install
	BALLBEAM_COMMAND="make lqr" $(PY) -m ballbeam_mjx lqr $(ARGS)

# Which signal carries the advantage: 5 actor observation subsets x 5 seeds, one program.
# At Table I's budget (20M env steps per run) the full-8 subset is Table I's run (same config
# and seeds) and is reused from table1.json, so 4 subsets x 5 seeds train in one program.
obs-ablation-gpu:
	BALLBEAM_COMMAND="make obs-ablation-gpu" python3 -m ballbeam_mjx ablation --preset gpu --hypothesis obs $(ARGS)

obs-ablation: install
	BALLBEAM_COMMAND="make obs-ablation" $(PY) -m ballbeam_mjx ablation --hypothesis obs $(ARGS)

# RL (committed policy), PID (v_max 0.1) and LQR under 16 conditions; CPU: 50 episodes
# into runs/robustness_cpu; robustness-full / -gpu: the full protocol (1000 x 10 s) into
# experiments/results (evaluation only: 37 minutes on 2 CPU cores).
robustness: install
	BALLBEAM_COMMAND="make robustness" $(PY) -m ballbeam_mjx robustness $(ARGS)

robustness-full: install
	BALLBEAM_COMMAND="make robustness-full" $(PY) -m ballbeam_mjx robustness --preset full $(ARGS)

robustness-gpu:
	BALLBEAM_COMMAND="make robustness-gpu" python3 -m ballbeam_mjx robustness --preset gpu $(ARGS)

notebook: install
	$(PY) -m pip install -q -e ".[test,notebook]"
	$(VENV)/bin/jupyter lab experiments/notebooks/explore_rollouts.ipynb

report: install
	$(PY) -m ballbeam_mjx report $(ARGS)

bench: install
	BALLBEAM_COMMAND="make bench" $(PY) -m ballbeam_mjx bench $(ARGS)

bench-gpu:
	BALLBEAM_COMMAND="make bench-gpu" python3 -m ballbeam_mjx bench --preset gpu $(ARGS)

# RL (committed policy) and PID (v_max 0.1) from the same start, side by side, e(t) under
# the frames: experiments/results/rl_vs_pid.mp4 and .gif (a few minutes on 2 CPU cores).
video: install
	$(PY) -m ballbeam_mjx render --controller rl,pid --start 0.15 --seconds 10 \
	  --out experiments/results/rl_vs_pid.mp4 $(ARGS)

clean:
	rm -rf runs .cache
