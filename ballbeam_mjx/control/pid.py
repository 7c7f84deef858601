"""Incremental (velocity-form) PID, the paper's high-level baseline (docs/task.md).

    a_k = Kp e'_k + (Kp dt / Ti) e_k + (Kp Td / dt) e''_k

Summed over steps this is a positional PID on the velocity command, which is why the
environment integrates increments into v_rz. The controller keeps its own error history
(e_{k-1}, e_{k-2}), initialised to e_0, so a ball at rest is first moved by the Ti term.

Under sensor noise the D term (Kp Td / dt times a second difference of the noisy e) is
mostly noise; :func:`make_filtered_controller` is the textbook remedy, a first-order
low-pass on the derivative (and optionally on e), which is the plain law at zero filter
time constants.
"""

from __future__ import annotations

import flax.struct
import jax.numpy as jnp

from .. import sensing
from ..observation import IDX
from .base import Controller


@flax.struct.dataclass
class PIDGains:
    kp: jnp.ndarray
    ti: jnp.ndarray  # s
    td: jnp.ndarray  # s

    @classmethod
    def make(cls, kp, ti, td) -> "PIDGains":
        f = lambda x: jnp.asarray(x, jnp.float32)
        return cls(kp=f(kp), ti=f(ti), td=f(td))


@flax.struct.dataclass
class PIDHistory:
    e1: jnp.ndarray  # e_{k-1}
    e2: jnp.ndarray  # e_{k-2}


def law(gains: PIDGains, e, de, dde, dt: float):
    """The incremental PID law, a = Kp e' + Kp dt / Ti e + Kp Td / dt e'', on the error
    ``e`` and its first and second differences ``de``, ``dde``: written once, evaluated by
    the PID controller (:func:`increment`, on its error history) and by RL-PID's actor head
    (rpo.pid_increment, on the observation's differences), so the two cannot drift apart."""
    return gains.kp * de + gains.kp * dt / gains.ti * e + gains.kp * gains.td / dt * dde


def increment(gains: PIDGains, e, hist: PIDHistory, dt: float):
    """One incremental-PID step: returns (a_k, new history)."""
    a = law(gains, e, e - hist.e1, e - 2.0 * hist.e1 + hist.e2, dt)
    return a, PIDHistory(e1=e, e2=hist.e1)


def positional(gains: PIDGains, errors, dt: float):
    """Positional PID u_k = Kp (e_k + dt/Ti sum_{j<=k} e_j + Td/dt (e_k - e_{k-1})), e_{-1} = e_0.

    Its first difference is the incremental law; kept for the equivalence test.
    """
    errors = jnp.asarray(errors, jnp.float32)
    prev = jnp.concatenate([errors[:1], errors[:-1]])
    return gains.kp * (errors + dt / gains.ti * jnp.cumsum(errors) + gains.td / dt * (errors - prev))


def make_controller(dt: float) -> Controller:
    """PID as a Controller: params are PIDGains, the state its error history; reads e only."""

    def init(params, full_obs):
        e0 = full_obs[IDX.e]
        return PIDHistory(e1=e0, e2=e0)

    def act(params, hist, full_obs):
        return increment(params, full_obs[IDX.e], hist, dt)

    def retarget(params, hist, shift):
        return PIDHistory(e1=hist.e1 + shift, e2=hist.e2 + shift)

    return Controller(name="pid", init=init, act=act, retarget=retarget)


# ---- PID with a filtered derivative (Table V) ------------------------------------------------
@flax.struct.dataclass
class FilteredPIDGains:
    """PID gains plus two filter time constants: ``tf`` on the D term and ``te`` on e
    (0: no filter). The textbook choice is tf = Td / N with N of 2..20."""

    kp: jnp.ndarray
    ti: jnp.ndarray  # s
    td: jnp.ndarray  # s
    tf: jnp.ndarray  # s, first-order low-pass on the derivative
    te: jnp.ndarray  # s, first-order low-pass on e (ahead of all three terms)

    @classmethod
    def make(cls, kp, ti, td, tf, te=0.0) -> "FilteredPIDGains":
        f = lambda x: jnp.asarray(x, jnp.float32)
        return cls(kp=f(kp), ti=f(ti), td=f(td), tf=f(tf), te=f(te))


FilteredPIDState = sensing.FilterState  # the filter's state is all the controller keeps


def filtered_increment(gains: FilteredPIDGains, e, st: FilteredPIDState, dt: float):
    """One step of the incremental PID with filtered derivative: returns (a_k, new state).

    The positional law u = Kp (e_f + (1/Ti) int e_f + Td D) on the filter that every
    controller on PID's information reads under noise (sensing.filter_update: e_f low-passed
    with Te, its derivative D with Tf), so

        a_k = u_k - u_k-1 = Kp (e_f,k - e_f,k-1) + Kp dt/Ti e_f,k + Kp Td (D_k - D_k-1)

    At Tf = Te = 0 this is the plain incremental law (e_f = e, D_k = e'_k / dt, so
    D_k - D_k-1 = e''_k / dt), within rounding."""
    new = sensing.filter_update(st, e, gains.tf, gains.te, dt)
    a = (gains.kp * (new.ef - st.ef) + gains.kp * dt / gains.ti * new.ef
         + gains.kp * gains.td * (new.d - st.d))
    return a, new


def make_filtered_controller(dt: float) -> Controller:
    """PID with filtered derivative as a Controller: params FilteredPIDGains; reads e only.
    It starts at rest on e_0 (filtered e = e_0, derivative 0), like the plain PID."""

    def init(params, full_obs):
        return sensing.filter_init(full_obs[IDX.e])

    def act(params, st, full_obs):
        return filtered_increment(params, full_obs[IDX.e], st, dt)

    def retarget(params, st, shift):
        return st.replace(ef=st.ef + shift)

    return Controller(name="pid_filtered", init=init, act=act, retarget=retarget)
