"""The straight-line Cholesky (small_linalg.py) against jax.scipy.linalg's, and MJX's step
through it against the library's: the same physics to float rounding."""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from ballbeam_mjx import small_linalg
from ballbeam_mjx.config import EnvConfig
from ballbeam_mjx.env import PHYSICS_STEPS, BallBeamEnv, physics_step


def _spd(rng, n, batch=4):
    a = rng.normal(size=(batch, n, n)).astype(np.float32)
    return a @ np.swapaxes(a, -1, -2) + n * np.eye(n, dtype=np.float32)


@pytest.mark.parametrize("n", [1, 2, 8])
@pytest.mark.parametrize("lower", [False, True])
def test_factor_and_solve_match_the_library(n, lower):
    rng = np.random.default_rng(n)
    a = _spd(rng, n)
    a[:, 0, -1] += 0.5 if n > 1 else 0.0  # not symmetric: each side reads its own triangle
    vec, mat = rng.normal(size=(4, n)).astype(np.float32), rng.normal(size=(4, n, 3)).astype(np.float32)
    lib_f, lib_s = jax.scipy.linalg.cho_factor, jax.scipy.linalg.cho_solve
    c_lib = jax.vmap(lambda m: lib_f(m, lower=lower)[0])(a)
    c_ours = jax.vmap(lambda m: small_linalg.cho_factor(m, lower=lower)[0])(a)
    np.testing.assert_allclose(c_ours, c_lib, rtol=2e-6, atol=2e-6)  # zeros where the library's are
    for b in (vec, mat):
        x_lib = jax.vmap(lambda c, v: lib_s((c, lower), v))(c_lib, b)
        x_ours = jax.vmap(lambda c, v: small_linalg.cho_solve((c, lower), v))(c_ours, b)
        np.testing.assert_allclose(x_ours, x_lib, rtol=1e-5, atol=1e-6)


def test_a_matrix_that_is_not_positive_definite_factors_to_nan_as_the_library():
    bad = jnp.diag(jnp.array([1.0, -1.0, 2.0]))
    for lower in (False, True):
        ours, lib = small_linalg.cho_factor(bad, lower)[0], jax.scipy.linalg.cho_factor(bad, lower)[0]
        np.testing.assert_array_equal(np.isnan(ours), np.isnan(lib))
        assert np.isnan(ours).sum() == 6


def test_large_or_batched_inputs_go_to_the_library():
    rng = np.random.default_rng(0)
    big = jnp.asarray(_spd(rng, small_linalg.MAX_N + 1, batch=1)[0])
    c = small_linalg.cho_factor(big)[0]
    np.testing.assert_allclose(c, jax.scipy.linalg.cho_factor(big)[0], rtol=1e-6)
    batched = jnp.asarray(_spd(rng, 3))
    cb = jax.scipy.linalg.cho_factor(batched)[0]
    b = jnp.ones((4, 3))
    np.testing.assert_allclose(small_linalg.cho_solve((cb, False), b),
                               jax.scipy.linalg.cho_solve((cb, False), b), rtol=1e-6)


def test_the_swap_lasts_only_inside_the_block_even_when_it_raises():
    library = (jax.scipy.linalg.cho_factor, jax.scipy.linalg.cho_solve)
    with pytest.raises(RuntimeError):
        with small_linalg.in_mjx():
            assert jax.scipy.linalg.cho_factor is small_linalg.cho_factor
            raise RuntimeError
    assert (jax.scipy.linalg.cho_factor, jax.scipy.linalg.cho_solve) == library


def test_the_mjx_step_through_it_has_no_library_call_and_the_same_physics():
    """The straight-line step compiles without LAPACK's custom calls; 600 physics steps
    (3.3 s) of a batch of climbing starts stay within float rounding of the library's."""
    env = BallBeamEnv(EnvConfig())
    straight = dataclasses.replace(env.cfg.physics, small_linalg=True)
    assert physics_step(straight) is PHYSICS_STEPS[True]
    assert physics_step(env.cfg.physics) is PHYSICS_STEPS[False]  # the default: the library
    data = jax.vmap(env.reset_to)(jnp.linspace(-0.3, 0.3, 8)).data
    data = data.replace(ctrl=data.ctrl + jnp.linspace(0.0, 0.3, 8)[:, None])  # a climb: rope slack and taut

    def roll(step):
        def body(d, _):
            d = jax.vmap(step, in_axes=(None, 0))(env.model, d)
            return d, (d.qpos, d.efc_force.sum(-1))
        return jax.jit(lambda d: jax.lax.scan(body, d, None, length=600)[1])

    texts = [roll(PHYSICS_STEPS[s]).lower(data).compile().as_text() for s in (False, True)]
    assert "lapack" in texts[0].lower() and "lapack" not in texts[1].lower()
    (q_lib, f_lib), (q_ours, f_ours) = (jax.device_get(roll(PHYSICS_STEPS[s])(data))
                                        for s in (False, True))
    assert np.abs(f_lib).max() > 0  # the rope constraint is active
    np.testing.assert_allclose(q_ours, q_lib, atol=2e-4)
    # the rope's impulse per start (a snap taut may fall one step earlier or later)
    np.testing.assert_allclose(f_ours.sum(0), f_lib.sum(0), rtol=1e-3)
