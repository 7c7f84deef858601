"""RL trained for sensor noise (Table V): randomised plants as data, the actor's frame
stack (memory) in training and in the evaluation's controller, and full-precision LQG."""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from brax.training.acme import running_statistics, specs

from ballbeam_mjx import batch_env, randomize, rpo, sensing
from ballbeam_mjx.config import ConfigError, EnvConfig
from ballbeam_mjx.control import lqr
from ballbeam_mjx.env import BallBeamEnv

SCALES = {"ball_mass": 1.25, "beam_mass": 0.8, "rope_length": 1.15}


def _host(tree):
    """Uncommitted arrays (the suite's shared jitted step then compiles once)."""
    return jax.tree_util.tree_map(
        lambda x: jnp.asarray(np.asarray(x)) if isinstance(x, jax.Array) else x, tree)


def test_a_plant_resets_and_steps_as_its_own_env(env, step_model):
    """A plant of the bank in the nominal env (its fields swapped in, its equilibrium at
    reset) is the env compiled with the changed masses and rope."""
    physics = randomize.scaled_physics(env.cfg.physics, SCALES)
    plant = _host(randomize.plant(physics))
    own = BallBeamEnv(EnvConfig(physics=physics))
    a, b = env.reset_to(0.3, plant=plant), own.reset_to(0.3)
    for x, y in [(a.data.qpos, b.data.qpos), (a.data.ctrl, b.data.ctrl),
                 (a.geo.int_vz, b.geo.int_vz), (a.tension, b.tension)]:
        np.testing.assert_allclose(x, y, rtol=1e-6, atol=1e-7)
    assert not np.allclose(a.data.qpos, env.reset_to(0.3).data.qpos)  # the rope moved the drone
    model_a = randomize.swap(_host(env.model), plant)
    for _ in range(3):
        a, b = step_model(model_a, a, 0.01), step_model(_host(own.model), b, 0.01)
    np.testing.assert_allclose(a.data.qpos, b.data.qpos, rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(a.full_obs, b.full_obs, rtol=1e-4, atol=1e-6)


def test_bank_draws_inside_the_ranges_and_rejects_bad_ones():
    ph = EnvConfig().physics
    bank = randomize.make_bank(ph, randomize.DEFAULT_RANGES, 5, seed=3)
    assert randomize.size(bank) == 5
    for field, lo, hi in randomize.DEFAULT_RANGES[:2]:
        x = np.asarray(getattr(bank, field)) / getattr(ph, field)
        assert np.all((x >= lo - 1e-6) & (x <= hi + 1e-6)) and np.ptp(x) > 0
    assert randomize.make_bank(ph, (), 5) is None
    for bad in [(("drone_mass", 0.9, 1.1),), (("ball_mass", 1.2, 0.8),)]:
        with pytest.raises(ConfigError, match="randomisation"):
            randomize.validate_ranges(bad)
    for kw in ({"obs_noise": (2.0, 1.0)}, {"history": -1}, {"randomize": (("rope", 1, 2),)}):
        with pytest.raises(ConfigError):
            dataclasses.replace(rpo.TrainConfig(), **kw).validate()


def _policy(env, history):
    cfg = rpo.TrainConfig(hidden=(8,), history=history)
    nets = rpo.make_networks(env, cfg)
    size = batch_env.actor_size(env, cfg)
    spec = {"state": specs.Array((size,), jnp.dtype("float32")),
            "privileged_state": specs.Array((8,), jnp.dtype("float32"))}
    return nets, running_statistics.init_state(spec), nets.policy_network.init(jax.random.PRNGKey(1))


@pytest.mark.parametrize("obs_filter", [None, sensing.FILTER])
def test_memory_policy_sees_what_the_training_sensors_show(env, obs_filter):
    """The controller of a policy with memory keeps the frames as training's sensors do
    (newest first, the first observation in every frame at episode start; through the
    filter when the policy trained through it), so its action is the network's on the
    same input; frames past ``frames`` are hidden; a goal switch moves the remembered e's."""
    nets, norm, policy = _policy(env, 4)
    ctrl = rpo.make_policy_controller(env, nets, obs_filter)
    obs = [jnp.arange(8, dtype=jnp.float32) * 0.01 + 0.1 * k for k in range(4)]
    mask = batch_env.actor_mask(jnp.ones(8), 4)
    cstate = ctrl.init((norm, policy, mask), obs[0])
    np.testing.assert_array_equal(cstate[1], np.stack([obs[0]] * 4))
    st = sensing.init(obs[0], jax.random.PRNGKey(0), 4)
    filt = None if obs_filter is None else (*obs_filter, env.cfg.task.dt)
    apply = lambda x: nets.policy_network.apply(norm, policy, {"state": x, "privileged_state": obs[0]})
    for o in obs:
        a, cstate = ctrl.act((norm, policy, mask), cstate, o)
        seen, st = sensing.observe(st, o, 0.0, filt=filt)
        np.testing.assert_array_equal(cstate[1], seen)
        want = env.cfg.task.a_max * jnp.tanh(apply(batch_env.actor_input(seen, mask, env.obs_idx))[0])
        np.testing.assert_allclose(a, want, rtol=1e-6)
    frames = cstate[1]
    if obs_filter is None:
        np.testing.assert_array_equal(frames, np.stack(obs[::-1]))
    else:  # the filter lags a rising e: the newest frame's e is behind the last e
        assert obs[0][0] < frames[0, 0] < obs[-1][0]
        np.testing.assert_array_equal(frames[:, 3:], np.stack(obs[::-1])[:, 3:])
    one = batch_env.actor_mask(jnp.ones(8), 4, frames=1)
    x = batch_env.actor_input(frames, one, env.obs_idx)
    assert np.all(np.asarray(x[8:]) == 0) and np.array_equal(x[:8], frames[0])
    moved = ctrl.retarget((norm, policy, mask), cstate, 0.2)
    np.testing.assert_allclose(moved[1][:, 0], frames[:, 0] + 0.2)
    np.testing.assert_array_equal(moved[1][:, 1:], frames[:, 1:])
    if obs_filter is not None:
        np.testing.assert_allclose(moved[0].ef, cstate[0].ef + 0.2)


def test_the_filtered_pid_is_the_pid_law_on_the_shared_filter():
    """One filter: the filtered PID's increment is the plain incremental law applied to
    what sensing.filtered_obs shows (e_f, e_f', e_f''), step after step."""
    from ballbeam_mjx.control import pid
    dt = 1.0 / 60.0
    g = pid.FilteredPIDGains.make(12.0, 0.8, 0.9, 0.06, 0.04)
    plain = pid.PIDGains.make(12.0, 0.8, 0.9)
    ctrl = pid.make_filtered_controller(dt)
    rng = np.random.default_rng(2)
    es = 0.2 + np.cumsum(rng.normal(0, 0.003, 40))
    full = lambda e: jnp.asarray([e, 0, 0, 0, 0, 0, 0, 0], jnp.float32)
    st, fst = ctrl.init(g, full(es[0])), sensing.filter_init(es[0])
    for e in es:
        a, st = ctrl.act(g, st, full(e))
        seen, fst = sensing.filtered_obs(fst, full(e), g.tf, g.te, dt)
        law = plain.kp * seen[1] + plain.kp * dt / plain.ti * seen[0] + plain.kp * plain.td / dt * seen[2]
        np.testing.assert_allclose(float(a), float(law), rtol=1e-4, atol=1e-7)


def test_policy_without_memory_is_unchanged(env):
    """history 0: the actor input is the masked observation, the controller stateless."""
    nets, norm, policy = _policy(env, 0)
    ctrl = rpo.make_policy_controller(env, nets)
    mask = jnp.ones(8).at[3:].set(0.0)
    o = jnp.arange(8, dtype=jnp.float32) * 0.1
    np.testing.assert_array_equal(batch_env.actor_input(o, mask, env.obs_idx), o * mask)
    assert ctrl.init((norm, policy, mask), o)[1].shape == ()


def test_lqg_and_lqr_multiply_at_full_precision():
    """Every product in the LQR and LQG controllers asks for HIGHEST precision: a GPU's
    default (TF32 operands) loses the filter's one-step increments."""
    A = np.eye(8) * 0.9
    p = lqr.LQGParams(K=jnp.ones(8), A=jnp.asarray(A, jnp.float32), B=jnp.ones(8),
                      L=jnp.ones((8, 6)) * 0.1)
    o = jnp.ones(8)
    for ctrl, params in ((lqr.make_lqg_controller(), p), (lqr.make_controller(), jnp.ones(8))):
        jaxpr = str(jax.make_jaxpr(lambda q, s, x: ctrl.act(q, s, x))(params, ctrl.init(params, o), o))
        dots = jaxpr.count("dot_general")
        assert dots >= 1 and jaxpr.count("precision=(Precision.HIGHEST, Precision.HIGHEST)") == dots
