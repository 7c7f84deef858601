"""The SE(3) geometric velocity controller: closed-loop step response in the env, and
pure-function checks (hover equilibrium, rotor lag, error signs, rotor allocation)."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

from ballbeam_mjx.control import geometric
from ballbeam_mjx.model import rotor_allocation, static_rope_tension


@pytest.fixture(scope="module")
def control():
    return jax.jit(geometric.control)


def _rot_z(psi):
    c, s = np.cos(psi), np.sin(psi)
    return jnp.asarray([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]], jnp.float32)


def _hover_args(env, pos_offset=(0.0, 0.0, 0.0), rot=None):
    L = env.cfg.physics.beam_length
    pos = jnp.asarray([L, 0.0, 1.52], jnp.float32) + jnp.asarray(pos_offset, jnp.float32)
    vel = jnp.zeros(3, jnp.float32)
    rot = jnp.eye(3, dtype=jnp.float32) if rot is None else rot
    omega = jnp.zeros(3, jnp.float32)
    return pos, vel, rot, omega, env.tip_xy, jnp.float32(0.0)


# ---- closed loop, in the environment ---------------------------------------------------

def test_vertical_velocity_step_settles_fast(env, step):
    """v_cmd 0 -> 0.1 m/s on an equilibrium start: within 10% before 0.3 s, and stays."""
    i, dt = env.idx, env.cfg.task.dt
    max_thrust = env.cfg.physics.max_thrust
    assert max_thrust == pytest.approx(6.0, abs=0.01)
    state = env.reset_to(0.5).replace(v_cmd=jnp.float32(0.1))
    xy0 = np.asarray(state.data.qpos[i.drone_qpos:i.drone_qpos + 2])
    n = int(round(0.6 / dt))
    vz, xy, ctrl, speeds = [], [], [], []
    for _ in range(n):
        state = step(state, 0.0)
        assert float(state.v_cmd) == pytest.approx(0.1)
        vz.append(float(state.data.qvel[i.drone_dof + 2]))
        xy.append(np.asarray(state.data.qpos[i.drone_qpos:i.drone_qpos + 2]))
        ctrl.append(np.asarray(state.data.ctrl))
        speeds.append(np.asarray(state.geo.rotor_speed))
    vz = np.array(vz)
    t = np.arange(1, n + 1) * dt
    inside = np.abs(vz - 0.1) <= 0.01
    # settling time: the first sample from which it stays inside until 0.6 s
    outside_idx = np.nonzero(~inside)[0]
    assert inside[-1], f"not settled at 0.6 s: v = {vz[-1]:.4f}"
    t_settle = t[outside_idx[-1] + 1] if outside_idx.size else t[0]
    assert t_settle < 0.3, f"settled only at {t_settle:.3f} s; v_z = {np.round(vz, 4)}"
    assert np.all(inside[t >= 0.3 - 1e-9])
    np.testing.assert_array_less(np.abs(np.array(xy) - xy0), 0.01)
    ctrl = np.array(ctrl)
    assert np.all(ctrl >= 0.0) and np.all(ctrl <= max_thrust + 1e-5)
    thrust_from_speed = env.geo.thrust_coeff * np.array(speeds) ** 2
    np.testing.assert_allclose(ctrl, thrust_from_speed, rtol=1e-5)


# ---- pure functions ---------------------------------------------------------------------

def test_hover_gives_equal_thrusts_summing_to_weight_plus_load(env, control):
    p = env.geo
    phys = env.cfg.physics
    load = static_rope_tension(phys, 0.5)
    s = geometric.init_state(p, load)
    # start the rotors off their hover speed: the lag must converge to the hover command
    s = s.replace(rotor_speed=s.rotor_speed * jnp.asarray([0.8, 0.9, 1.1, 1.2], jnp.float32))
    args = _hover_args(env)
    for _ in range(200):
        thrusts, s = control(p, s, *args)
    thrusts = np.asarray(thrusts, np.float64)
    target = phys.drone_mass * phys.gravity + load
    np.testing.assert_allclose(thrusts, thrusts.mean(), rtol=1e-5)
    assert thrusts.sum() == pytest.approx(target, rel=1e-4)
    # zero velocity error: the preloaded integrator does not move
    assert float(s.int_vz) == pytest.approx(float(geometric.init_state(p, load).int_vz), rel=1e-6)


def test_equilibrium_init_state_needs_no_transient(env, control):
    p = env.geo
    load = static_rope_tension(env.cfg.physics, 0.3)
    s0 = geometric.init_state(p, load)
    thrusts, s1 = control(p, s0, *_hover_args(env))
    np.testing.assert_allclose(np.asarray(s1.rotor_speed), np.asarray(s0.rotor_speed), rtol=1e-5)
    assert float(jnp.sum(thrusts)) == pytest.approx(
        env.cfg.physics.drone_mass * env.cfg.physics.gravity + load, rel=1e-4)


def test_rotor_lag_is_first_order_and_faster_up_than_down(env, control):
    p = env.geo
    phys = env.cfg.physics
    dt = float(p.dt)
    assert dt == pytest.approx(1.0 / env.cfg.task.low_level_hz)
    s_hover = geometric.init_state(p, static_rope_tension(phys, 0.5))
    w_cmd = float(s_hover.rotor_speed[0])  # the hover command at zero error
    for factor, tau in ((0.7, phys.tau_up), (1.3, phys.tau_down)):
        s = s_hover.replace(rotor_speed=s_hover.rotor_speed * factor)
        w0 = float(s.rotor_speed[0])
        _, s1 = control(p, s, *_hover_args(env))
        frac = (np.asarray(s1.rotor_speed) - w0) / (w_cmd - w0)
        np.testing.assert_allclose(frac, 1.0 - np.exp(-dt / tau), rtol=2e-3)


@pytest.mark.parametrize(
    "offset,rotor_hi,rotor_lo",
    [((0.05, 0.0, 0.0), 0, 2),   # drone at +x: tilt thrust to -x, rotor 0 (+x arm) pushes more
     ((0.0, 0.05, 0.0), 1, 3)],  # drone at +y: tilt to -y, rotor 1 (+y arm) pushes more
)
def test_position_error_tilts_the_drone_back(env, control, offset, rotor_hi, rotor_lo):
    p = env.geo
    s = geometric.init_state(p, static_rope_tension(env.cfg.physics, 0.5))
    thrusts, _ = control(p, s, *_hover_args(env, pos_offset=offset))
    f = np.asarray(thrusts)
    others = [k for k in range(4) if k not in (rotor_hi, rotor_lo)]
    assert f[rotor_hi] > f[rotor_lo] + 1e-3
    assert f[others[0]] == pytest.approx(f[others[1]], abs=1e-4)


def test_yaw_error_is_corrected(env, control):
    """Yawed by +0.1 rad: the controller asks for a negative yaw moment."""
    p = env.geo
    s = geometric.init_state(p, static_rope_tension(env.cfg.physics, 0.5))
    thrusts, _ = control(p, s, *_hover_args(env, rot=_rot_z(0.1)))
    wrench = rotor_allocation(env.cfg.physics) @ np.asarray(thrusts, np.float64)
    assert wrench[3] < -1e-4
    assert abs(wrench[1]) < 1e-4 and abs(wrench[2]) < 1e-4


def test_upward_velocity_command_raises_thrust(env, control):
    p = env.geo
    s = geometric.init_state(p, static_rope_tension(env.cfg.physics, 0.5))
    pos, vel, rot, omega, ref_xy, _ = _hover_args(env)
    f0, _ = control(p, s, pos, vel, rot, omega, ref_xy, jnp.float32(0.0))
    f_up, _ = control(p, s, pos, vel, rot, omega, ref_xy, jnp.float32(0.1))
    f_dn, _ = control(p, s, pos, vel, rot, omega, ref_xy, jnp.float32(-0.1))
    assert float(jnp.sum(f_up)) > float(jnp.sum(f0)) > float(jnp.sum(f_dn))


def test_thrusts_saturate_within_rotor_limits(env, control):
    p = env.geo
    s = geometric.init_state(p, static_rope_tension(env.cfg.physics, 0.5))
    pos, vel, rot, omega, ref_xy, _ = _hover_args(env)
    for v_ref in (-5.0, 5.0):
        ss = s
        for _ in range(100):
            f, ss = control(p, ss, pos, vel, rot, omega, ref_xy, jnp.float32(v_ref))
            f = np.asarray(f)
            assert np.all(f >= 0.0) and np.all(f <= env.cfg.physics.max_thrust * (1 + 1e-6))
        assert abs(float(ss.int_vz)) <= env.cfg.geometric.integrator_limit + 1e-6


def test_rotor_allocation_inverse(env):
    A = rotor_allocation(env.cfg.physics)
    A_inv = np.asarray(env.geo.alloc_inv, np.float64)
    np.testing.assert_allclose(A @ A_inv, np.eye(4), atol=1e-5)
    np.testing.assert_allclose(A_inv @ A, np.eye(4), atol=1e-5)
    rng = np.random.default_rng(0)
    wrench = np.array([8.0, 0.05, -0.03, 0.01])
    np.testing.assert_allclose(A @ (A_inv @ wrench), wrench, rtol=1e-5, atol=1e-7)
    f = rng.uniform(0.5, 3.0, 4)
    np.testing.assert_allclose(A_inv @ (A @ f), f, rtol=1e-5)


def test_rotor_allocation_matches_the_mujoco_actuators(env):
    """The wrench the controller assumes equals what MuJoCo applies for those thrusts."""
    m, i = env.mj_model, env.idx
    A = rotor_allocation(env.cfg.physics)
    d = mujoco.MjData(m)
    rng = np.random.default_rng(1)
    for _ in range(3):
        f = rng.uniform(0.5, 5.0, 4)
        d.ctrl[:] = f
        mujoco.mj_forward(m, d)
        q = d.qfrc_actuator[i.drone_dof:i.drone_dof + 6]  # world force, body torque
        np.testing.assert_allclose(q[:2], 0.0, atol=1e-9)
        np.testing.assert_allclose([q[2], q[3], q[4], q[5]], A @ f, rtol=1e-9, atol=1e-12)


# ---- closed loop recovery from x/y and yaw offsets ------------------------------------------

def _yaw(q) -> float:
    w, x, y, z = (float(v) for v in q)
    return float(np.arctan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z)))


@pytest.mark.parametrize("dx,dy,psi", [(0.04, -0.03, 0.0), (0.0, 0.0, 0.3)])
def test_closed_loop_recovers_from_xy_and_yaw_offsets(env, step, set_qpos, dx, dy, psi):
    """The drone started off the beam tip (x, y) or yawed, with v_cmd 0, in the env (rope,
    beam and ball attached): within 2 s the x/y error is under a fifth of the offset and the
    yaw under a fifth of its start, and the episode goes on (no termination)."""
    i = env.idx
    state = env.reset_to(0.5)
    q0 = i.drone_qpos
    state = set_qpos(state, q0, state.data.qpos[q0] + dx)
    state = set_qpos(state, q0 + 1, state.data.qpos[q0 + 1] + dy)
    state = set_qpos(state, slice(q0 + 3, q0 + 7),
                     jnp.asarray([np.cos(psi / 2), 0.0, 0.0, np.sin(psi / 2)], jnp.float32))
    tip = np.asarray(env.tip_xy)
    err = lambda s: float(np.linalg.norm(np.asarray(s.data.qpos[q0:q0 + 2]) - tip))
    err0, worst = err(state), 0.0
    for _ in range(int(round(2.0 / env.cfg.task.dt))):
        state = step(state, 0.0)
        worst = max(worst, err(state))
    assert not bool(state.done)
    assert err(state) <= 0.2 * max(err0, 0.01) + 2e-3, (err0, err(state))
    assert worst <= max(err0, 0.01) + 0.02, worst  # no excursion on the way back
    assert abs(_yaw(state.data.qpos[q0 + 3:q0 + 7])) <= 0.2 * abs(psi) + 0.01
