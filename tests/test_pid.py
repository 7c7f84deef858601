"""Incremental PID (docs/task.md): a_k = Kp e'_k + (Kp dt/Ti) e_k + (Kp Td/dt) e''_k."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from ballbeam_mjx.control import pid

DT = 1.0 / 60.0
GAINS = [(8.0, 1.0, 1.0), (2.5, 0.4, 0.05), (0.7, 3.0, 0.0)]


def _errors(n=60, seed=0):
    rng = np.random.default_rng(seed)
    # a ball-like error: smooth drift plus noise, in metres
    return (0.3 * np.cos(np.linspace(0, 4, n)) + 0.01 * rng.standard_normal(n)).astype(np.float32)


def _iterate(gains, errors, dt=DT):
    hist = pid.PIDHistory(e1=jnp.float32(errors[0]), e2=jnp.float32(errors[0]))
    out = []
    for e in errors:
        a, hist = pid.increment(gains, jnp.float32(e), hist, dt)
        out.append(float(a))
    return np.array(out)


def _reference(kp, ti, td, errors, dt=DT):
    """The paper's formula in float64 with history e_{-1} = e_{-2} = e_0."""
    e = np.asarray(errors, np.float64)
    e1 = np.concatenate([e[:1], e[:-1]])
    e2 = np.concatenate([e[:1], e[:1], e[:-2]])
    return kp * (e - e1) + kp * dt / ti * e + kp * td / dt * (e - 2 * e1 + e2)


@pytest.mark.parametrize("kp,ti,td", GAINS)
def test_increment_matches_the_spec_formula(kp, ti, td):
    errors = _errors(seed=1)
    a = _iterate(pid.PIDGains.make(kp, ti, td), errors)
    ref = _reference(kp, ti, td, errors)
    scale = np.max(np.abs(ref))
    np.testing.assert_allclose(a, ref, rtol=1e-5, atol=1e-6 * scale)


@pytest.mark.parametrize("kp,ti,td", GAINS)
def test_increment_is_first_difference_of_positional(kp, ti, td):
    gains = pid.PIDGains.make(kp, ti, td)
    errors = _errors(seed=2)
    a = _iterate(gains, errors)
    u = np.asarray(pid.positional(gains, errors, DT), np.float64)
    scale = np.max(np.abs(u))
    tol = dict(rtol=1e-5, atol=2e-6 * scale)
    np.testing.assert_allclose(a[1:], np.diff(u), **tol)
    # summed: sum_j<=k a_j = u_k - Kp e_0 (the history starts at e_0, no initial kick)
    np.testing.assert_allclose(np.cumsum(a), u - kp * errors[0], **tol)


@pytest.mark.parametrize("e0", [0.2, -0.35])
def test_ball_at_rest_is_moved_by_the_integral_term_only(e0):
    kp, ti, td = 8.0, 1.0, 1.0
    gains = pid.PIDGains.make(kp, ti, td)
    hist = pid.PIDHistory(e1=jnp.float32(e0), e2=jnp.float32(e0))
    a, hist = pid.increment(gains, jnp.float32(e0), hist, DT)
    assert float(a) == pytest.approx(kp * DT / ti * e0, rel=1e-6)
    # positive error (ball beyond the goal, toward the tip) -> positive increment (the
    # drone climbs, the tip rises, the ball rolls back toward the pivot)
    assert np.sign(float(a)) == np.sign(e0)
    assert float(hist.e1) == pytest.approx(e0) and float(hist.e2) == pytest.approx(e0)
    # still at rest on the next step: the same increment again
    a2, _ = pid.increment(gains, jnp.float32(e0), hist, DT)
    assert float(a2) == pytest.approx(float(a), rel=1e-6)


def test_each_term_has_the_documented_sign():
    gains = pid.PIDGains.make(2.0, 1e9, 0.0)  # P only (Ti huge)
    hist = pid.PIDHistory(e1=jnp.float32(0.1), e2=jnp.float32(0.1))
    a, _ = pid.increment(gains, jnp.float32(0.12), hist, DT)
    assert float(a) == pytest.approx(2.0 * 0.02, rel=1e-4)
    gains = pid.PIDGains.make(2.0, 1e9, 0.5)  # D term: e'' = e - 2 e1 + e2
    hist = pid.PIDHistory(e1=jnp.float32(0.1), e2=jnp.float32(0.1))
    a, _ = pid.increment(gains, jnp.float32(0.12), hist, DT)
    assert float(a) == pytest.approx(2.0 * 0.02 + 2.0 * 0.5 / DT * 0.02, rel=1e-4)


def test_make_controller_reproduces_increment():
    gains = pid.PIDGains.make(8.0, 1.0, 1.0)
    ctrl = pid.make_controller(DT)
    assert ctrl.name == "pid"
    errors = _errors(n=40, seed=3)
    rng = np.random.default_rng(4)
    # full observations whose other entries are noise: PID must read e only
    obs = rng.standard_normal((len(errors), 8)).astype(np.float32)
    obs[:, 0] = errors
    cstate = ctrl.init(gains, jnp.asarray(obs[0]))
    assert float(cstate.e1) == float(cstate.e2) == pytest.approx(errors[0])
    act = jax.jit(ctrl.act)
    actions = []
    for o in obs:
        a, cstate = act(gains, cstate, jnp.asarray(o))
        actions.append(float(a))
    np.testing.assert_allclose(actions, _iterate(gains, errors), rtol=1e-5, atol=1e-7)
