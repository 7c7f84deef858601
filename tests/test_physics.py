"""The MJX model against textbook physics (docs/task.md, physics defaults).

* a ball on a beam held at angle theta accelerates at -(5/7) g sin(theta) along it
  (plus the centrifugal term p omega^2 when the beam turns);
* the drone hovers at total thrust = weight + rope tension, and the tension is the
  static value g (m_beam L/2 + m_ball p_b) / L;
* a slack rope carries no tension and the beam then falls freely under gravity.

Accelerations are measured from velocity differences: the integrator is semi-implicit
Euler (v_{n+1} = v_n + h a_n), so velocity increments are exact for a constant
acceleration while position-based fits are biased by h.
"""

from __future__ import annotations

import copy

import mujoco
import numpy as np
import pytest

from ballbeam_mjx.model import static_rope_tension

G = 9.81


@pytest.fixture(scope="module")
def held_model(env, put_model):
    """The env's model with the beam "held": a huge hinge armature, and the rope limit
    moved out of reach so the drone cannot pull on the beam."""
    m = copy.deepcopy(env.mj_model)
    m.dof_armature[env.idx.beam_dof] = 1e6
    m.tendon_range[env.idx.rope] = (0.0, 10.0)
    return put_model(m)


def _series(states, fn):
    return np.array([float(fn(s)) for s in states])


@pytest.mark.parametrize("theta", [0.05, -0.1])
def test_ball_on_held_beam_accelerates_at_five_sevenths_g_sin_theta(
        env, step_model, held_model, set_qpos, theta):
    i = env.idx
    dt = env.cfg.task.dt
    state = set_qpos(env.reset_to(0.5), i.beam_qpos, theta)
    states = [state]
    for _ in range(20):
        states.append(step_model(held_model, states[-1], 0.0))
    th = _series(states, lambda s: s.data.qpos[i.beam_qpos])
    v = _series(states, lambda s: s.data.qvel[i.ball_dof])
    p = _series(states, lambda s: s.data.qpos[i.ball_qpos])
    assert np.max(np.abs(th - theta)) < 1e-4, "the beam was not held"
    assert 0.05 < p.min() and p.max() < 0.95
    slope = np.polyfit(np.arange(len(v)) * dt, v, 1)[0]
    expected = -(5.0 / 7.0) * G * np.sin(theta)
    assert np.sign(slope) == np.sign(expected), "ball rolls the wrong way"
    assert slope == pytest.approx(expected, rel=0.02)
    # constant acceleration: every velocity increment is the same
    np.testing.assert_allclose(np.diff(v) / dt, expected, rtol=0.02)


def test_ball_on_turning_beam_feels_the_centrifugal_term(env, step_model, held_model):
    """Beam held turning at omega: p'' = (5/7) (p omega^2 - g sin(theta))."""
    i = env.idx
    dt = env.cfg.task.dt
    omega = 1.0
    state = env.reset_to(0.8)  # the beam swings from -0.05 to +0.05 rad over 6 steps
    data = state.data
    state = state.replace(data=data.replace(qpos=data.qpos.at[i.beam_qpos].set(-0.05),
                                            qvel=data.qvel.at[i.beam_dof].set(omega)))
    states = [state]
    for _ in range(6):
        states.append(step_model(held_model, states[-1], 0.0))
    th = _series(states, lambda s: s.data.qpos[i.beam_qpos])
    w = _series(states, lambda s: s.data.qvel[i.beam_dof])
    v = _series(states, lambda s: s.data.qvel[i.ball_dof])
    p = _series(states, lambda s: s.data.qpos[i.ball_qpos])
    np.testing.assert_allclose(w, omega, rtol=1e-4)
    measured = np.diff(v) / dt
    # Over one 60 Hz step the velocity gains h * sum_j a(q_j), j = 0..n-1, with q_j the
    # positions at the START of each physics substep: on average half a substep before
    # the step's midpoint (0.5 h omega = 2.8 mrad here, 2% of the acceleration).
    h = env.mj_model.opt.timestep
    th_mid = 0.5 * (th[1:] + th[:-1]) - 0.5 * h * omega
    p_mid = 0.5 * (p[1:] + p[:-1]) - 0.5 * h * 0.5 * (v[1:] + v[:-1])
    expected = (5.0 / 7.0) * (p_mid * omega**2 - G * np.sin(th_mid))
    without = -(5.0 / 7.0) * G * np.sin(th_mid)
    assert th[-1] > 0.04 and np.all(expected - without > 0.5)  # the term is not small here
    np.testing.assert_allclose(measured, expected, rtol=0.02)


@pytest.mark.parametrize("p_b", [0.3, 0.7])
def test_hover_thrust_is_weight_plus_static_rope_tension(env, step, p_b):
    i, phys = env.idx, env.cfg.physics
    state = env.reset_to(p_b)
    for _ in range(90):  # 1.5 s with v_cmd = 0
        state = step(state, 0.0)
    d = state.data
    assert float(state.v_cmd) == 0.0
    assert abs(float(d.qpos[i.beam_qpos])) < 1e-3, "beam did not stay level"
    assert abs(float(d.qvel[i.drone_dof + 2])) < 1e-3, "drone is not hovering"
    p_now = float(d.qpos[i.ball_qpos])
    assert p_now == pytest.approx(p_b, abs=5e-3)
    tension = float(state.tension)
    weight = phys.drone_mass * phys.gravity
    thrust = float(np.sum(np.asarray(d.ctrl)))
    assert thrust == pytest.approx(weight + tension, rel=0.01)
    static = static_rope_tension(phys, p_now)
    # the hand formula, independently of the package helper
    assert static == pytest.approx(G * (0.2 * 1.0 / 2 + 0.05 * p_now) / 1.0, rel=1e-12)
    assert tension == pytest.approx(static, rel=0.02)


def _free_fall_accelerations(m: mujoco.MjModel, idx, p_b: float) -> np.ndarray:
    """Hinge and slide accelerations of the level beam + ball with nothing holding the
    tip, from the model's masses and inertias (2-dof mass matrix, gravity only)."""
    beam = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, "beam")
    ball = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, "ball")
    m_beam, m_ball = m.body_mass[beam], m.body_mass[ball]
    cx = m.body_ipos[beam][0]  # beam centre of mass along the beam
    h = m.body_pos[ball][2]  # ball centre above the beam axis
    g = -m.opt.gravity[2]
    # hinge axis is -y: rotating the ball's offset (p_b, 0, h) gives a slide coupling -m h
    inertia = (m.body_inertia[beam][1] + m_beam * cx**2 + m.body_inertia[ball][1]
               + m_ball * (p_b**2 + h**2) + m.dof_armature[idx.beam_dof])
    coupling = -m_ball * h
    m_slide = m_ball + m.dof_armature[idx.ball_dof]
    mass = np.array([[inertia, coupling], [coupling, m_slide]])
    torque = np.array([-g * (m_beam * cx + m_ball * p_b), 0.0])
    return np.linalg.solve(mass, torque)


@pytest.mark.parametrize("p_b", [0.2, 0.8])
def test_slack_rope_has_no_tension_and_beam_falls_freely(env, step, set_qpos, p_b):
    i, phys = env.idx, env.cfg.physics
    dt = env.cfg.task.dt
    state = env.reset_to(p_b)
    state = set_qpos(state, i.drone_qpos + 2, float(state.data.qpos[i.drone_qpos + 2]) - 0.05)
    states = [state]
    for _ in range(3):
        states.append(step(states[-1], 0.0))
    for s in states[1:]:
        assert float(s.data.ten_length[i.rope]) < phys.rope_length - 0.005, "rope not slack"
        assert float(s.tension) == 0.0
    omega = _series(states, lambda s: s.data.qvel[i.beam_dof])
    alpha = omega[1:] / (np.arange(1, len(omega)) * dt)
    expected = _free_fall_accelerations(env.mj_model, i, p_b)[0]
    assert expected < -10.0  # sanity: the beam tip falls faster than g
    np.testing.assert_allclose(alpha, expected, rtol=0.01)
    # ...and the rope catches the beam again once the gap closes
    s = states[-1]
    for _ in range(6):
        s = step(s, 0.0)
    assert float(s.tension) > 0.5


DERIVED = ("body_subtreemass", "body_invweight0", "dof_invweight0", "tendon_invweight0",
           "tendon_length0", "actuator_length0")


@pytest.mark.parametrize("edit", [{"ball_mass": 0.065, "beam_mass": 0.26, "rope_length": 0.6},
                                  {}])
def test_config_edited_model_equals_the_model_compiled_from_edited_xml(edit, tmp_path):
    """Masses and lengths written into the MjModel give the same derived constants and
    the same 1 s trajectory as an XML that holds those values, compiled by MuJoCo."""
    import dataclasses
    from ballbeam_mjx.config import PhysicsConfig
    from ballbeam_mjx.model import load_mjmodel
    cfg = dataclasses.replace(PhysicsConfig(), **edit)
    edited, _ = load_mjmodel(cfg)
    xml = tmp_path / "edited.xml"
    mujoco.mj_saveLastXML(str(xml), edited)  # the last parsed MJCF, with edited's values
    compiled = mujoco.MjModel.from_xml_path(str(xml))
    for field in DERIVED:
        np.testing.assert_allclose(getattr(edited, field), getattr(compiled, field),
                                   rtol=1e-6, atol=1e-9, err_msg=field)
    trajectories = []
    for m in (edited, compiled):
        d = mujoco.MjData(m)
        d.ctrl[:] = 0.25 * 9.81 * (cfg.drone_mass + 0.5 * cfg.beam_mass + cfg.ball_mass)
        out = []
        for _ in range(int(round(1.0 / m.opt.timestep))):
            mujoco.mj_step(m, d)
            out.append(d.qpos.copy())
        trajectories.append(np.asarray(out))
    # The saved XML holds its numbers to 6-7 digits: trajectories agree to that precision.
    np.testing.assert_allclose(trajectories[0], trajectories[1], rtol=0, atol=1e-5)
