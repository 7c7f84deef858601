"""Load the MJCF, apply the physics config to the compiled MjModel, name the indices.

The XML holds the default system; every physical number of PhysicsConfig is written into
the MjModel here (masses, inertias, lengths, rope limit, rotor gear), so one config is
the single source of truth and no edited copy of the XML is ever needed.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import mujoco
import numpy as np

from .config import ConfigError, PhysicsConfig

BEAM_THICKNESS = 0.01  # m (visual/inertia only; box half-height 0.005)
ROPE_ANCHOR_OFFSET = 0.02  # m, rope anchor below the drone's centre of mass
# The rope limit is a (stiff) soft constraint: under the ~1.2 N static load it stretches
# about 1e-5 m. Starting at that stretch keeps the constraint active from the first step,
# so an equilibrium start has no drop-and-catch transient.
ROPE_PRESTRETCH = 1e-5  # m


@dataclasses.dataclass(frozen=True)
class Indices:
    """Addresses into qpos/qvel/bodies that the environment needs."""

    beam_qpos: int
    beam_dof: int
    ball_qpos: int
    ball_dof: int
    drone_qpos: int  # first of 7 (pos 3, quat 4)
    drone_dof: int  # first of 6 (lin vel world 3, ang vel body 3)
    drone_body: int
    tip_site: int
    rope: int


def _compile(path: Path) -> mujoco.MjModel:
    if not path.is_file():
        raise ConfigError(f"no MJCF file at {path}")
    try:
        return mujoco.MjModel.from_xml_path(str(path))
    except ValueError as err:  # MuJoCo's XML errors
        raise ConfigError(f"could not load MJCF {path}: {str(err).splitlines()[0]}") from err


def _ids(m: mujoco.MjModel, path: Path, kind, names) -> list[int]:
    """The ids of named MJCF elements, with a clear error for a missing one."""
    out = []
    for name in names:
        i = mujoco.mj_name2id(m, kind, name)
        if i < 0:
            raise ConfigError(f"MJCF {path} has no {kind.name[6:].lower()} {name!r}")
        out.append(i)
    return out


def _write_beam_and_ball(m: mujoco.MjModel, physics: PhysicsConfig, beam_b, ball_b, ball_j,
                         tip) -> None:
    """Beam: a uniform box from the pivot to the tip. Ball: a solid sphere on top of it;
    rolling adds 2/5 m to the slide inertia."""
    L, r = physics.beam_length, physics.ball_radius
    m.body_pos[beam_b] = (0.0, 0.0, physics.pivot_height)
    m.body_mass[beam_b] = physics.beam_mass
    m.body_ipos[beam_b] = (L / 2, 0.0, 0.0)
    w, t = 0.04, BEAM_THICKNESS
    mb = physics.beam_mass
    m.body_inertia[beam_b] = (mb * (w**2 + t**2) / 12, mb * (L**2 + t**2) / 12, mb * (L**2 + w**2) / 12)
    beam_geom = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, "beam_geom")
    m.geom_size[beam_geom] = (L / 2, w / 2, t / 2)
    m.geom_pos[beam_geom] = (L / 2, 0.0, 0.0)
    m.site_pos[tip] = (L, 0.0, 0.0)
    m.body_pos[ball_b] = (0.0, 0.0, t / 2 + r)
    m.body_mass[ball_b] = physics.ball_mass
    m.body_inertia[ball_b] = (0.4 * physics.ball_mass * r**2,) * 3
    m.dof_armature[m.jnt_dofadr[ball_j]] = 0.4 * physics.ball_mass
    ball_geom = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, "ball_geom")
    m.geom_size[ball_geom][0] = r


def _write_drone(m: mujoco.MjModel, physics: PhysicsConfig, drone_b, drone_j, rope,
                 site) -> int:
    """Drone above the tip with the rope exactly taut; rotors in a "+" layout at
    arm_length, thrust along body z, yaw moment per newton. Returns the drone's qpos address."""
    L = physics.beam_length
    m.body_mass[drone_b] = physics.drone_mass
    m.body_inertia[drone_b] = physics.drone_inertia
    m.site_pos[site("rope_anchor")] = (0.0, 0.0, -ROPE_ANCHOR_OFFSET)
    hover_z = physics.pivot_height + physics.rope_length + ROPE_ANCHOR_OFFSET + ROPE_PRESTRETCH
    qadr = m.jnt_qposadr[drone_j]
    m.qpos0[qadr:qadr + 7] = (L, 0.0, hover_z, 1.0, 0.0, 0.0, 0.0)
    m.body_pos[drone_b] = (L, 0.0, hover_z)
    m.tendon_range[rope] = (0.0, physics.rope_length)
    signs = (-1.0, 1.0, -1.0, 1.0)
    l = physics.arm_length
    for k, pos in enumerate(((l, 0, 0), (0, l, 0), (-l, 0, 0), (0, -l, 0))):
        m.site_pos[site(f"rotor{k}")] = pos
        m.actuator_gear[k] = (0, 0, 1, 0, 0, signs[k] * physics.moment_coeff)
        m.actuator_ctrlrange[k] = (0.0, physics.max_thrust)
    return int(qadr)


def load_mjmodel(physics: PhysicsConfig) -> tuple[mujoco.MjModel, Indices]:
    """Compile the MJCF and write the physics config into the model."""
    path = Path(physics.mjcf_path)
    m = _compile(path)
    obj = mujoco.mjtObj
    beam_j, ball_j, drone_j = _ids(m, path, obj.mjOBJ_JOINT, ("beam_hinge", "ball_slide", "drone_free"))
    beam_b, ball_b, drone_b = _ids(m, path, obj.mjOBJ_BODY, ("beam", "ball", "drone"))
    site = lambda name: _ids(m, path, obj.mjOBJ_SITE, (name,))[0]
    tip = site("beam_tip")
    rope = mujoco.mj_name2id(m, obj.mjOBJ_TENDON, "rope")
    if rope < 0 or m.nu != 4:
        raise ConfigError(f"MJCF {path} needs a tendon 'rope' and 4 rotor actuators")

    m.opt.timestep = physics.physics_dt
    m.opt.iterations = physics.solver_iterations
    m.opt.ls_iterations = physics.ls_iterations
    m.opt.gravity[:] = (0.0, 0.0, -physics.gravity)
    _write_beam_and_ball(m, physics, beam_b, ball_b, ball_j, tip)
    qadr = _write_drone(m, physics, drone_b, drone_j, rope, site)
    # Derived constants (subtree masses, *_invweight0 that set the rope limit's softness,
    # lengths at qpos0) were computed by the compiler from the XML's values: recompute
    # them from the values written above, as if the XML had held them.
    mujoco.mj_setConst(m, mujoco.MjData(m))

    idx = Indices(
        beam_qpos=int(m.jnt_qposadr[beam_j]), beam_dof=int(m.jnt_dofadr[beam_j]),
        ball_qpos=int(m.jnt_qposadr[ball_j]), ball_dof=int(m.jnt_dofadr[ball_j]),
        drone_qpos=qadr, drone_dof=int(m.jnt_dofadr[drone_j]), drone_body=int(drone_b),
        tip_site=int(tip), rope=int(rope))
    return m, idx


def static_rope_tension(physics: PhysicsConfig, p_b, ball_mass=None, beam_mass=None):
    """Rope tension holding a level beam with the ball at rest at p_b (torque about pivot);
    the masses default to the config's (a randomised plant passes its own, traced)."""
    g, L = physics.gravity, physics.beam_length
    ball = physics.ball_mass if ball_mass is None else ball_mass
    beam = physics.beam_mass if beam_mass is None else beam_mass
    return g * (beam * L / 2 + ball * p_b) / L


def rotor_allocation(physics: PhysicsConfig) -> np.ndarray:
    """Matrix A with [f_total, Mx, My, Mz] = A @ rotor_thrusts ("+" layout, body frame)."""
    l, km = physics.arm_length, physics.moment_coeff
    return np.array([
        [1.0, 1.0, 1.0, 1.0],
        [0.0, l, 0.0, -l],
        [-l, 0.0, l, 0.0],
        [-km, km, -km, km],
    ])
