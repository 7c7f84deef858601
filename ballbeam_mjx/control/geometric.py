"""SE(3) geometric velocity controller (Lee, Leok, McClamroch 2010) in pure JAX.

The low level of the hierarchy, run at 180 Hz: it tracks v_ref = (0, 0, v_z) while holding
x, y over the beam tip and yaw at 0, and returns four rotor thrusts after allocation,
saturation and first-order rotor lag (on rotor speed, faster up than down).

The vertical loop has integral action, preloaded with the static rope tension at reset:
with proportional action alone the ~1 N rope load makes the drone sink (docs/task.md, hierarchy).
"""

from __future__ import annotations

import flax.struct
import jax.numpy as jnp
import numpy as np

from ..config import GeometricConfig, PhysicsConfig
from ..model import rotor_allocation


@flax.struct.dataclass
class GeoState:
    """Controller memory: integral of the vertical velocity error, rotor speeds."""

    int_vz: jnp.ndarray  # m (integral of v_z - v_ref)
    rotor_speed: jnp.ndarray  # (4,) rad/s


@flax.struct.dataclass
class GeoParams:
    """Everything the controller reads, as arrays (so vmapped gains are possible)."""

    mass: jnp.ndarray
    inertia: jnp.ndarray  # (3,)
    gravity: jnp.ndarray
    kx_xy: jnp.ndarray
    kv_xy: jnp.ndarray
    kv_z: jnp.ndarray
    ki_z: jnp.ndarray
    k_att: jnp.ndarray  # (3,)
    k_rate: jnp.ndarray  # (3,)
    max_tilt: jnp.ndarray
    int_limit: jnp.ndarray
    alloc_inv: jnp.ndarray  # (4, 4)
    thrust_coeff: jnp.ndarray
    max_thrust: jnp.ndarray
    tau_up: jnp.ndarray
    tau_down: jnp.ndarray
    dt: jnp.ndarray  # low-level period


def make_params(physics: PhysicsConfig, gains: GeometricConfig, dt: float) -> GeoParams:
    f = lambda x: jnp.asarray(x, dtype=jnp.float32)
    return GeoParams(
        mass=f(physics.drone_mass), inertia=f(physics.drone_inertia), gravity=f(physics.gravity),
        kx_xy=f(gains.kx_xy), kv_xy=f(gains.kv_xy), kv_z=f(gains.kv_z), ki_z=f(gains.ki_z),
        k_att=f(gains.k_att), k_rate=f(gains.k_rate), max_tilt=f(gains.max_tilt),
        int_limit=f(gains.integrator_limit),
        alloc_inv=f(np.linalg.inv(rotor_allocation(physics))),
        thrust_coeff=f(physics.thrust_coeff), max_thrust=f(physics.max_thrust),
        tau_up=f(physics.tau_up), tau_down=f(physics.tau_down), dt=f(dt))


def init_state(p: GeoParams, extra_load) -> GeoState:
    """Hover in equilibrium: rotors already at the thrust that carries weight + load."""
    per_rotor = (p.mass * p.gravity + extra_load) / 4.0
    speed = jnp.sqrt(per_rotor / p.thrust_coeff) * jnp.ones(4, jnp.float32)
    int_vz = -extra_load / (p.mass * p.ki_z)  # preloaded integrator: -m ki I = load
    return GeoState(int_vz=jnp.asarray(int_vz, jnp.float32), rotor_speed=speed)


def _vee(m):
    return jnp.array([m[2, 1], m[0, 2], m[1, 0]])


def desired_wrench(p: GeoParams, s: GeoState, pos, vel, rot, omega, pos_ref_xy, v_ref_z):
    """Lee's law: desired collective thrust and body moments, and the new integral.

    pos, vel: world frame; rot: body-to-world rotation; omega: body-frame angular velocity.
    """
    ev_z = vel[2] - v_ref_z
    int_vz = jnp.clip(s.int_vz + ev_z * p.dt, -p.int_limit, p.int_limit)
    acc_xy = -p.kx_xy * (pos[:2] - pos_ref_xy) - p.kv_xy * vel[:2]
    acc_z = -p.kv_z * ev_z - p.ki_z * int_vz
    # Limit the tilt of the commanded thrust vector so x/y hold never starves lift.
    tilt_cap = jnp.tan(p.max_tilt) * (p.gravity + acc_z)
    norm_xy = jnp.linalg.norm(acc_xy) + 1e-9
    acc_xy = acc_xy * jnp.minimum(1.0, jnp.maximum(tilt_cap, 0.0) / norm_xy)
    force = p.mass * jnp.concatenate([acc_xy, (p.gravity + acc_z)[None]])

    b3 = rot[:, 2]
    thrust = jnp.dot(force, b3)
    b3d = force / (jnp.linalg.norm(force) + 1e-9)
    b1c = jnp.array([1.0, 0.0, 0.0])  # yaw hold at 0
    b2d = jnp.cross(b3d, b1c)
    b2d = b2d / (jnp.linalg.norm(b2d) + 1e-9)
    b1d = jnp.cross(b2d, b3d)
    rot_d = jnp.stack([b1d, b2d, b3d], axis=1)
    e_rot = 0.5 * _vee(rot_d.T @ rot - rot.T @ rot_d)
    moment = -p.k_att * e_rot - p.k_rate * omega + jnp.cross(omega, p.inertia * omega)
    return thrust, moment, int_vz


def control(p: GeoParams, s: GeoState, pos, vel, rot, omega, pos_ref_xy, v_ref_z):
    """One 180 Hz step: returns (rotor thrusts (4,), new state)."""
    thrust, moment, int_vz = desired_wrench(p, s, pos, vel, rot, omega, pos_ref_xy, v_ref_z)
    f_cmd = p.alloc_inv @ jnp.concatenate([thrust[None], moment])
    f_cmd = jnp.clip(f_cmd, 0.0, p.max_thrust)
    w_cmd = jnp.sqrt(f_cmd / p.thrust_coeff)
    tau = jnp.where(w_cmd > s.rotor_speed, p.tau_up, p.tau_down)
    w = s.rotor_speed + (w_cmd - s.rotor_speed) * (1.0 - jnp.exp(-p.dt / tau))
    thrusts = p.thrust_coeff * w * w
    return thrusts, GeoState(int_vz=int_vz, rotor_speed=w)
