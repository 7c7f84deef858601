"""Cholesky factorisation and solves of MJX's small dense matrices as straight-line code.

MJX factors the joint-space inertia M (``smooth.factor_m``) and the Newton solver's
Hessian (``solver._update_gradient``) with ``jax.scipy.linalg.cho_factor`` and solves with
``cho_solve``: three factorisations' worth of library calls per physics step. For this
model (nv = 8) each is a batch of 8 x 8 matrices, and on a GPU each library call is a
cuSOLVER ``potrf`` or two cuBLAS ``trsm`` with their pointer-array set-up kernels and
copies: about a fifth of a high-level step's kernels at 1,000 envs, and a third of its
device time at 262,144 (the largest single kernel is ``potrf``, which tiles for large
matrices). Written out in whole-matrix operations the same arithmetic is a few dozen
multiply-adds per env that XLA fuses with their neighbours into a few kernels.

:func:`in_mjx` swaps these functions in while MuJoCo's step is traced
(``env.physics_step``), so MJX's own code runs unchanged; :func:`cho_factor` and
:func:`cho_solve` are drop-in replacements for the two ``jax.scipy.linalg`` functions
(same arguments, same layout of the factor), and hand larger or complex matrices back to
the library. The sums run in another order than LAPACK's or cuSOLVER's, so results agree
with theirs to float rounding (tests/test_small_linalg.py).
"""

from __future__ import annotations

import contextlib
import threading

import jax
import jax.numpy as jnp

MAX_N = 16  # larger matrices go to the library: the straight-line program grows with n
_LIBRARY = (jax.scipy.linalg.cho_factor, jax.scipy.linalg.cho_solve)
_LOCK = threading.Lock()


def _small(*arrays) -> bool:
    return all(a.ndim >= 1 and a.shape[-1] <= MAX_N and jnp.issubdtype(a.dtype, jnp.floating)
               for a in arrays)


def cholesky_lower(a: jax.Array) -> jax.Array:
    """L with L L^T = a (read from a's lower triangle), zeros above; where a is not
    positive definite its triangle is NaN, as ``jax.lax.linalg.cholesky``'s. ``a``: [n, n].
    Right-looking: column k of L from the k-th pivot, then its outer product leaves the
    trailing block; each step a few whole-matrix operations, so the program stays small
    (written entry by entry it runs a little faster at large batch but compiles 1.3-1.7x
    as long on a GPU: PERF.md)."""
    n = a.shape[-1]
    rows = jnp.arange(n)
    cols, pivots = [], []
    for k in range(n):
        pivots.append(a[k, k])
        col = jnp.where(rows >= k, a[:, k] / jnp.sqrt(a[k, k]), 0.0)
        cols.append(col)
        a = a - col[:, None] * col[None, :]
    ok = jnp.all(jnp.stack(pivots) > 0)
    return jnp.where(ok | ~jnp.tri(n, dtype=bool), jnp.stack(cols, axis=1), jnp.nan)


def cho_factor(a, lower: bool = False, overwrite_a: bool = False, check_finite: bool = True):
    """``jax.scipy.linalg.cho_factor``: (c, lower), c triangular with zeros elsewhere."""
    a = jnp.asarray(a)
    if not _small(a):
        return _LIBRARY[0](a, lower=lower, overwrite_a=overwrite_a, check_finite=check_finite)
    factor = _batched(cholesky_lower, a.ndim - 2)
    if lower:
        return factor(a), lower
    return jnp.swapaxes(factor(jnp.swapaxes(a, -1, -2)), -1, -2), lower


def _substitute(lo, b, backward: bool):
    """x with lo x = b (forward) or lo^T x = b (backward), lo lower triangular [n, n], b [n]
    or [n, m]: each unknown in turn, its column then taken off the remaining right side."""
    n = lo.shape[-1]
    rows = jnp.arange(n)
    x = [None] * n
    for k in (reversed(range(n)) if backward else range(n)):
        x[k] = b[k] / lo[k, k]
        col = jnp.where(rows < k, lo[k, :], 0.0) if backward else jnp.where(rows > k, lo[:, k], 0.0)
        b = b - (col * x[k] if x[k].ndim == 0 else col[:, None] * x[k][None, :])
    return jnp.stack(x)


def cho_solve(c_and_lower, b, overwrite_b: bool = False, check_finite: bool = True):
    """``jax.scipy.linalg.cho_solve``: x with a x = b for the factor of :func:`cho_factor`."""
    c, lower = c_and_lower
    c, b = jnp.asarray(c), jnp.asarray(b)
    if not _small(c) or b.dtype != c.dtype or c.ndim != 2 or b.ndim not in (1, 2):
        return _LIBRARY[1](c_and_lower, b, overwrite_b=overwrite_b, check_finite=check_finite)
    lo = c if lower else c.T  # a = lo lo^T
    return _substitute(lo, _substitute(lo, b, backward=False), backward=True)


def _batched(fn, batch_dims: int):
    for _ in range(batch_dims):
        fn = jax.vmap(fn)
    return fn


@contextlib.contextmanager
def in_mjx():
    """Within the block, ``jax.scipy.linalg.cho_factor`` / ``cho_solve`` are this module's
    (MJX looks them up at call time). Held under a lock so that two threads tracing at
    once (the training loop's overlapped compile) cannot restore each other's swap; code
    that calls the two functions while another thread is inside gets the same arithmetic."""
    with _LOCK:
        jax.scipy.linalg.cho_factor, jax.scipy.linalg.cho_solve = cho_factor, cho_solve
        try:
            yield
        finally:
            jax.scipy.linalg.cho_factor, jax.scipy.linalg.cho_solve = _LIBRARY
