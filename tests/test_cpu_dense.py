"""The CPU's dense layers (cpu_dense.py): the same function, forward bitwise and gradients to
float rounding, and the networks of rpo.network_factory use them on the CPU."""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
from brax.training.acme import running_statistics

from ballbeam_mjx import cpu_dense, rpo
from ballbeam_mjx.observation import SIZE


def test_matmul_is_x_at_w_with_the_same_gradients():
    kx, kw, kg = jax.random.split(jax.random.PRNGKey(0), 3)
    x = jax.random.normal(kx, (32, 16, 8))  # a batch of [T, B] samples, as the loss's
    w = jax.random.normal(kw, (8, 64))
    g = jax.random.normal(kg, (32, 16, 64))
    np.testing.assert_array_equal(cpu_dense.matmul(x, w), x @ w)
    (fast_x, fast_w), (plain_x, plain_w) = (
        jax.vjp(f, x, w)[1](g) for f in (cpu_dense.matmul, jnp.matmul))
    np.testing.assert_allclose(fast_x, plain_x, rtol=1e-5, atol=1e-4)
    np.testing.assert_allclose(fast_w, plain_w, rtol=1e-5, atol=1e-3)


def _nets_and_params():
    cfg = dataclasses.replace(rpo.TrainConfig(), hidden=(64, 64))
    obs_size = {"state": (SIZE,), "privileged_state": (SIZE,)}
    nets = rpo.network_factory(cfg)(obs_size, 1, running_statistics.normalize)
    kp, kv, ko = jax.random.split(jax.random.PRNGKey(1), 3)
    obs = {k: jax.random.normal(ko, (64, SIZE)) for k in obs_size}
    norm = running_statistics.init_state(
        {k: jax.ShapeDtypeStruct((SIZE,), jnp.float32) for k in obs_size})
    return nets, nets.policy_network.init(kp), nets.value_network.init(kv), norm, obs


def test_the_networks_on_the_cpu_run_their_dense_layers_through_it():
    """Same outputs as the library's dense layers, gradients to rounding, and the fast
    weight gradient in the traced program (its optimisation barrier)."""
    assert jax.default_backend() == "cpu"
    nets, policy_params, value_params, norm, obs = _nets_and_params()
    fast_policy, fast_value = nets.policy_network.apply, nets.value_network.apply
    plain_policy = fast_policy.__wrapped__  # the library's apply (functools.wraps)
    np.testing.assert_array_equal(fast_policy(norm, policy_params, obs),
                                  plain_policy(norm, policy_params, obs))

    def loss(apply):
        return lambda p: jnp.sum(jnp.tanh(apply(norm, p, obs)))
    fast, plain = jax.grad(loss(fast_policy))(policy_params), jax.grad(loss(plain_policy))(
        policy_params)
    for a, b in zip(jax.tree_util.tree_leaves(fast), jax.tree_util.tree_leaves(plain)):
        np.testing.assert_allclose(a, b, rtol=1e-5, atol=1e-5)
    traced = str(jax.make_jaxpr(jax.grad(lambda p: jnp.sum(fast_value(norm, p, obs))))(
        value_params))
    assert traced.count("optimization_barrier") == 3  # one per dense layer of the critic
    assert "optimization_barrier" not in str(jax.make_jaxpr(jax.grad(loss(plain_policy)))(
        policy_params))
