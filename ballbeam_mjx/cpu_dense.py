"""The networks' dense layers with a weight gradient XLA:CPU computes fast.

Why: XLA:CPU lowers the gradient of a dense layer's kernel, x^T dy over the batch, by first
copying dy into a transposed [features, batch] buffer and then contracting the batch axis
of two operands laid out in different orders, a form it runs up to about 20x slower than
the same contraction of x^T laid out [inputs, batch] against dy as it is (248 against 13 us
for the first layer of the 64 x 64 networks at 1024 samples, 211 against 86 us for the
second; experiments/results/PERF.md, the `make train` section). :func:`matmul` is
``x @ w`` with that gradient written out: x^T is materialised (an optimisation barrier
keeps XLA from folding the transpose back into the dot) and contracted against dy as it
comes. The forward pass and the arithmetic are the same; only the order of the weight
gradient's sum can change its last bits.

:func:`apply_fast` runs a flax module's ``apply`` with every ``nn.Dense`` routed through
it (``flax.linen.intercept_methods``: scoped to the call, nothing patched globally). The
networks use it on the CPU only (rpo.network_factory); an accelerator keeps XLA's own.
"""

from __future__ import annotations

import functools

import flax.linen as nn
import jax
import jax.numpy as jnp


@jax.custom_vjp
def matmul(x, w):
    """``x @ w`` for x [..., inputs] and w [inputs, features]."""
    return jnp.matmul(x, w)


def _matmul_fwd(x, w):
    return jnp.matmul(x, w), (x, w)


def _matmul_bwd(res, g):
    x, w = res
    x_t = jax.lax.optimization_barrier(x.reshape(-1, x.shape[-1]).T)  # [inputs, batch]
    return jnp.matmul(g, w.T), jnp.matmul(x_t, g.reshape(-1, g.shape[-1]))


matmul.defvjp(_matmul_fwd, _matmul_bwd)


def _plain_f32_dense(module) -> bool:
    """An nn.Dense that computes exactly ``x @ kernel + bias`` in its parameters' float32:
    no dtype, precision or dot_general of its own, its parameters made (init makes them)."""
    return (isinstance(module, nn.Dense) and module.dtype is None and module.precision is None
            and module.dot_general is None and module.dot_general_cls is None
            and module.param_dtype == jnp.float32 and module.has_variable("params", "kernel"))


def _dense(next_fun, args, kwargs, context):
    """A plain nn.Dense call as ``matmul(x, kernel) + bias``; any other call as it is."""
    module = context.module
    if not (context.method_name == "__call__" and _plain_f32_dense(module)):
        return next_fun(*args, **kwargs)
    (x,) = args
    params = module.variables["params"]
    y = matmul(x, params["kernel"])
    return y + params["bias"] if module.use_bias else y


def apply_fast(apply):
    """``apply`` (a function that calls flax modules' ``apply``) with their dense layers
    through :func:`matmul`."""

    @functools.wraps(apply)
    def wrapped(*args, **kwargs):
        with nn.intercept_methods(_dense):
            return apply(*args, **kwargs)
    return wrapped
