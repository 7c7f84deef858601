"""Cholesky factorisation and solves of MJX's small dense matrices as straight-line code.

MJX factors the joint-space inertia M (``smooth.factor_m``) and the Newton solver's
Hessian (``solver._update_gradient``) with ``jax.scipy.linalg.cho_factor`` and solves with
``cho_solve``: three factorisations' worth of library calls per physics step. For this
model (nv = 8) each is a batch of 8 x 8 matrices, and on a GPU each library call is a
cuSOLVER ``potrf`` or two cuBLAS ``trsm`` with their pointer-array set-up kernels and
copies: about a fifth of a high-level step's kernels at 1,000 envs, and a third of its
device time at 262,144 (the largest single kernel is ``potrf``, which tiles for large
matrices). Written out element by element the same arithmetic is a few dozen scalar
multiply-adds per env that XLA fuses with their neighbours into one kernel.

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

MAX_N = 16  # larger matrices go to the library: straight-line code grows as n^3
_LIBRARY = (jax.scipy.linalg.cho_factor, jax.scipy.linalg.cho_solve)
_LOCK = threading.Lock()


def _small(*arrays) -> bool:
    return all(a.ndim >= 1 and a.shape[-1] <= MAX_N and jnp.issubdtype(a.dtype, jnp.floating)
               for a in arrays)


def cholesky_lower(a):
    n = a.shape[-1]
    lo = [[None] * n for _ in range(n)]
    pivots = []
    for j in range(n):
        diag = a[j, j]
        for k in range(j):
            diag = diag - lo[j][k] * lo[j][k]
        pivots.append(diag)
        root = jnp.sqrt(diag)
        lo[j][j] = root
        for i in range(j + 1, n):
            s = a[i, j]
            for k in range(j):
                s = s - lo[i][k] * lo[j][k]
            lo[i][j] = s / root
    zero = jnp.zeros((), a.dtype)
    full = jnp.stack([jnp.stack([lo[i][j] if j <= i else zero for j in range(n)])
                      for i in range(n)])
    ok = jnp.all(jnp.stack(pivots) > 0)
    return jnp.where(ok | ~jnp.tri(n, dtype=bool), full, jnp.nan)


def cho_factor(a, lower: bool = False, overwrite_a: bool = False, check_finite: bool = True):
    """``jax.scipy.linalg.cho_factor``: (c, lower), c triangular with zeros elsewhere."""
    a = jnp.asarray(a)
    if not _small(a):
        return _LIBRARY[0](a, lower=lower, overwrite_a=overwrite_a, check_finite=check_finite)
    factor = _batched(cholesky_lower, a.ndim - 2)
    if lower:
        return factor(a), lower
    return jnp.swapaxes(factor(jnp.swapaxes(a, -1, -2)), -1, -2), lower


def _forward(lo_at, b, n):
    x = []
    for i in range(n):
        s = b[i]
        for k in range(i):
            s = s - lo_at(i, k) * x[k]
        x.append(s / lo_at(i, i))
    return x


def _solve(c, b, lower: bool):
    n = c.shape[-1]
    lo_at = (lambda i, k: c[i, k]) if lower else (lambda i, k: c[k, i])
    y = _forward(lo_at, b, n)
    up_at = lambda i, k: lo_at(n - 1 - k, n - 1 - i)
    x = _forward(up_at, y[::-1], n)[::-1]
    return jnp.stack(x)


def cho_solve(c_and_lower, b, overwrite_b: bool = False, check_finite: bool = True):
    """``jax.scipy.linalg.cho_solve``: x with a x = b for the factor of :func:`cho_factor`."""
    c, lower = c_and_lower
    c, b = jnp.asarray(c), jnp.asarray(b)
    if not _small(c) or b.dtype != c.dtype or c.ndim != 2 or b.ndim not in (1, 2):
        return _LIBRARY[1](c_and_lower, b, overwrite_b=overwrite_b, check_finite=check_finite)
    return _solve(c, b, lower)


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
