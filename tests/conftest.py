"""Shared fixtures: one environment and as few jitted functions as possible.

Each distinct jitted function of the environment step costs 10-20 s of XLA compile on a
2-core CPU, so the whole suite shares three of them (all session-scoped):

* ``step``        jax.jit(env.step) on the default model (most tests);
* ``step_model``  the same step with the mjx.Model as an argument, so tests that edit the
                  MjModel (a "held" beam, a disabled rope) reuse one executable;
* ``vstep``       jax.jit(jax.vmap(env.step)) for the batch test.

Actions are always passed as strong float32 scalars: a Python float, a numpy float32 and
a jnp.float32 are three different cache keys for a jitted function.

A persistent XLA compilation cache is shared by the whole session: both xdist workers and
every subprocess a test starts (the train, lqr, robustness... commands) load a program any
of them compiled before instead of compiling it again. It is JAX_COMPILATION_CACHE_DIR
when set (``make test``: .cache/jax, kept between runs) or BALLBEAM_JAX_CACHE_DIR, else a
temporary directory made by the controller, passed on in the environment, removed at the
end.

The program cache (ballbeam_mjx/program_cache.py, on under make) is off for the suite:
a program read back from disk is not traced again, so a test that patches a traced
function would run the unpatched program. Its own tests and the fault campaign's
training processes (none patched) turn it on in a tmp_path.
"""

from __future__ import annotations

import copy
import os
import shutil
import tempfile

# The suite's time is XLA compiles on 2 cores (about half of its CPU time), and the tests
# check behaviour, not speed: LLVM's backend optimisation off cuts a compile by about a
# fifth; XLA:CPU's older elemental emitters instead of its fusion emitters, in one codegen
# thread, by about two fifths more (experiments/results/PERF.md, the suite). Set before
# JAX starts, and inherited by the subprocesses the CLI tests start.
SUITE_XLA_FLAGS = ("--xla_backend_optimization_level=0", "--xla_cpu_use_fusion_emitters=false",
                   "--xla_cpu_parallel_codegen_split_count=1")
_flags = os.environ.get("XLA_FLAGS", "")
os.environ["XLA_FLAGS"] = " ".join([_flags] + [f for f in SUITE_XLA_FLAGS
                                               if f.split("=")[0] not in _flags]).strip()

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from mujoco import mjx

from ballbeam_mjx.env import BallBeamEnv

CACHE_ENV = "JAX_COMPILATION_CACHE_DIR"
MIN_COMPILE_ENV = "JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS"
_own_cache = None  # the temporary cache this (controller) process made


def pytest_configure(config):
    """Before xdist starts its workers (they inherit os.environ) and before any compile."""
    global _own_cache
    os.environ.pop("BALLBEAM_PROGRAM_CACHE_DIR", None)  # inherited by workers and subprocesses
    if not os.environ.get(CACHE_ENV):
        if os.environ.get("BALLBEAM_JAX_CACHE_DIR"):
            os.environ[CACHE_ENV] = os.environ["BALLBEAM_JAX_CACHE_DIR"]
        else:
            _own_cache = os.environ[CACHE_ENV] = tempfile.mkdtemp(prefix="ballbeam-jax-cache-")
    os.environ.setdefault(MIN_COMPILE_ENV, "0.5")
    jax.config.update("jax_compilation_cache_dir", os.environ[CACHE_ENV])
    jax.config.update("jax_persistent_cache_min_compile_time_secs",
                      float(os.environ[MIN_COMPILE_ENV]))


def pytest_collection_modifyitems(session, config, items):
    """The end-to-end tests (marked ``heavy``: whole jobs, subprocesses) first, dealt
    alternately to the two halves of the list: xdist's worksteal gives each worker one
    contiguous half, so each starts with its share of them and the light tests fill the
    end. Started last, one of them would leave the other worker idle for minutes."""
    heavy = [i for i in items if i.get_closest_marker("heavy")]
    light = [i for i in items if not i.get_closest_marker("heavy")]
    half = len(light) // 2
    items[:] = heavy[0::2] + light[:half] + heavy[1::2] + light[half:]


def pytest_unconfigure(config):
    if _own_cache is not None:
        shutil.rmtree(_own_cache, ignore_errors=True)


def uncommitted(tree):
    """Host round trip of every jax array (uncommitted, like the env's own reset data).

    Mixing committed (device_put) model arrays with uncommitted state arrays gives a
    different cache key on the second call and a full recompile.
    """
    return jax.tree_util.tree_map(
        lambda x: jnp.asarray(np.asarray(x)) if isinstance(x, jax.Array) else x, tree)


class JitStep:
    """Calls a jitted step with the action as a strong float32; exposes the jitted fn."""

    def __init__(self, jitted):
        self.jitted = jitted

    def __call__(self, *args):
        *rest, action = args
        return self.jitted(*rest, jnp.asarray(action, jnp.float32))


@pytest.fixture(scope="session")
def env() -> BallBeamEnv:
    return BallBeamEnv()


@pytest.fixture(scope="session")
def step(env) -> JitStep:
    return JitStep(jax.jit(env.step))


@pytest.fixture(scope="session")
def vstep(env) -> JitStep:
    return JitStep(jax.jit(jax.vmap(env.step)))


@pytest.fixture(scope="session")
def step_model(env):
    """``step_model(model, state, a)``: env.step with an explicit (edited) mjx.Model."""

    def _step(model, state, a):
        local = copy.copy(env)
        local.model = model
        return local.step(state, a)

    return JitStep(jax.jit(_step))


@pytest.fixture(scope="session")
def put_model():
    """mjx.put_model of an edited MjModel, as uncommitted arrays (see ``uncommitted``)."""
    return lambda mj_model: uncommitted(mjx.put_model(mj_model))


def _set_qpos(state, index, value):
    data = state.data
    return state.replace(data=data.replace(qpos=data.qpos.at[index].set(value)))


@pytest.fixture(scope="session")
def set_qpos():
    """``set_qpos(state, index, value)``: a copy of an env state with one qpos entry set."""
    return _set_qpos
