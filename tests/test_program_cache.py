"""The program cache: a program read back from disk runs as the traced one (in a new
process too, where nothing was lowered before), its file name changes with whatever
shapes it, and training through it is bitwise training without it."""

from __future__ import annotations

import dataclasses
import subprocess
import sys

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from ballbeam_mjx import program_cache, training
from ballbeam_mjx.config import EnvConfig, EvalConfig
from ballbeam_mjx.experiments import presets
from ballbeam_mjx.paths import REPO_ROOT

# A function with the CPU's lazily bound kernels in it (LAPACK's Cholesky, as MJX's
# constraint solve), a nested output tree and a Python side effect at trace time.
SCRIPT = """
import sys, jax, jax.numpy as jnp, numpy as np
from ballbeam_mjx import program_cache
traced = []
def fn(x, extra):
    traced.append(1)
    m = x @ x.T + 4 * jnp.eye(x.shape[0])
    y = jax.scipy.linalg.cho_solve(jax.scipy.linalg.cho_factor(m), extra["b"])
    return {"y": y, "n": (jnp.sum(y), x.shape[0])}
run = program_cache.cached(fn, "script", {"v": 1})
x = jnp.arange(12.0).reshape(3, 4) / 7
out = run(x, {"b": jnp.ones((3, 2))})
want = jax.jit(fn)(x, {"b": jnp.ones((3, 2))})
same = all(np.array_equal(a, b) for a, b in zip(jax.tree.leaves(out), jax.tree.leaves(want)))
print(len(traced) - 1, same, jax.tree.structure(out) == jax.tree.structure(want))
"""


def _script(cache, check=True):
    env = {"BALLBEAM_PROGRAM_CACHE_DIR": str(cache), "PATH": "/usr/bin:/bin",
           "PYTHONPATH": str(REPO_ROOT), "JAX_PLATFORMS": "cpu"}
    proc = subprocess.run([sys.executable, "-c", SCRIPT], cwd=REPO_ROOT, env=env,
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr[-2000:]
    return proc.stdout.split()


def test_a_program_read_back_in_a_new_process_runs_as_the_traced_one(tmp_path):
    # The first process traces fn to export it (one trace beyond the plain jit's); the
    # second reads it back and never traces it: only the plain jit for comparison does.
    assert _script(tmp_path) == ["1", "True", "True"]
    assert len(list(tmp_path.glob("script-*.jaxexport"))) == 1
    assert _script(tmp_path) == ["0", "True", "True"]


def test_off_without_a_directory_and_a_damaged_file_is_exported_again(tmp_path, monkeypatch):
    traced = []

    def fn(x):
        traced.append(1)
        return x * 2

    monkeypatch.delenv(program_cache.ENV_VAR, raising=False)
    assert float(program_cache.cached(fn, "f", {})(jnp.float32(3))) == 6 and len(traced) == 1
    monkeypatch.setenv(program_cache.ENV_VAR, str(tmp_path))
    program_cache.cached(fn, "f", {})(jnp.float32(3))
    (path,) = tmp_path.glob("f-*.jaxexport")
    path.write_bytes(path.read_bytes()[:100])
    assert float(program_cache.cached(fn, "f", {})(jnp.float32(5))) == 10
    assert len(traced) == 3 and len(path.read_bytes()) > 100  # exported again, replaced
    program_cache.cached(fn, "f", {})(jnp.float32(5))
    assert len(traced) == 3  # read back


class _Static:
    """Static node data as MJX keeps it: equal by value, printed with its address."""

    def __init__(self, v):
        self.v = v

    def __eq__(self, other):
        return isinstance(other, _Static) and self.v == other.v

    def __hash__(self):
        return hash(self.v)


@jax.tree_util.register_pytree_node_class
class _Node:
    def __init__(self, x, static):
        self.x, self.static = x, static

    def tree_flatten(self):
        return (self.x,), self.static

    @classmethod
    def tree_unflatten(cls, static, children):
        return cls(children[0], static)


def test_the_file_name_changes_with_what_shapes_the_program_and_only_with_that(tmp_path,
                                                                              monkeypatch):
    x = jnp.zeros((2, 3))
    key = lambda *args, k=None, files=(): program_cache.program_key(
        "p", k or {"a": 1}, args, files)
    base = key(_Node(x, _Static(1)))
    assert key(_Node(jnp.ones((2, 3)), _Static(1))) == base  # values and addresses: no
    others = [key(_Node(x, _Static(1)), k={"a": 2}), key(_Node(jnp.zeros((3, 2)), _Static(1))),
              key(_Node(x.astype(jnp.int32), _Static(1))), key({"x": x})]
    (tmp_path / "m.xml").write_text("<mujoco/>")
    others.append(key(_Node(x, _Static(1)), files=(tmp_path / "m.xml",)))
    monkeypatch.setattr(program_cache, "code_fingerprint", lambda: "another commit")
    others.append(key(_Node(x, _Static(1))))
    assert len(set(others + [base])) == len(others) + 1


@pytest.mark.heavy
def test_training_through_the_cache_is_bitwise_the_plain_training(tmp_path, monkeypatch):
    """What make train (cache on) gives is what the suite (cache off) tests. (A program read
    back is the same StableHLO, hence the same executable: the test above.)"""
    cfg = dataclasses.replace(presets.TRAIN["smoke"], total_env_steps=2 * 128)
    monitor = EvalConfig(episodes=4, duration_s=0.5)

    def train():
        out = training.train(EnvConfig(), cfg, [training.Variant()], monitor)
        return jax.tree.leaves((out.ts.params, out.history["reward_per_step"],
                                out.history["eval_se_mm"]))

    monkeypatch.delenv(program_cache.ENV_VAR, raising=False)
    plain = train()
    monkeypatch.setenv(program_cache.ENV_VAR, str(tmp_path))
    got = train()
    assert all(np.array_equal(np.asarray(a), np.asarray(b)) for a, b in zip(plain, got))
    assert {p.name.split("-")[0] for p in tmp_path.iterdir()} == {"train_chunk", "monitor"}
