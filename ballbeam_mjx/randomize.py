"""Domain randomisation: a bank of perturbed plants as data (Table V's noise-trained RL).

Training with randomised ball mass, beam mass and rope length needs a different MjModel
per episode. MuJoCo compiles models on the host, so the bank is made once: ``n`` plants
drawn uniformly in the ranges, each compiled by model.load_mjmodel (so mj_setConst's
derived constants follow), and only the MJX model fields the three physics numbers touch
(:data:`MODEL_FIELDS`) stacked over plants. Inside the jitted program an episode holds an
index into the bank; ``step`` swaps that plant's fields into the nominal model and
``reset_to`` starts from that plant's equilibrium (its qpos0, its static rope load). One
compile serves every plant, as in the robustness suite.
"""

from __future__ import annotations

import dataclasses
from typing import Optional

import flax.struct
import jax
import jax.numpy as jnp
import numpy as np
from mujoco import mjx

from .config import ConfigError, PhysicsConfig
from .model import load_mjmodel

# The MJX model fields a change of ball mass, beam mass or rope length edits (tests hold
# that nothing else moves): masses, inertias and lengths, and what mj_setConst derives.
MODEL_FIELDS = ("body_mass", "body_inertia", "dof_armature", "qpos0", "body_pos", "tendon_range",
                "body_subtreemass", "body_invweight0", "dof_invweight0", "dof_M0",
                "tendon_invweight0", "tendon_length0", "cam_poscom0", "light_poscom0")
PHYSICS_FIELDS = ("ball_mass", "beam_mass", "rope_length")  # what may be randomised

# The ranges (docs/beyond.md, sensing), as scales of the nominal value: masses +-30%, rope +-20%.
DEFAULT_RANGES = (("ball_mass", 0.7, 1.3), ("beam_mass", 0.7, 1.3), ("rope_length", 0.8, 1.2))


@flax.struct.dataclass
class Plant:
    """One plant (or, stacked, a bank of them): what reset and step need of it."""

    fields: dict  # MODEL_FIELDS -> the MJX model's arrays
    ball_mass: jnp.ndarray  # kg, for the reset's static rope load
    beam_mass: jnp.ndarray  # kg

    @property
    def qpos0(self):
        return self.fields["qpos0"]


def validate_ranges(ranges) -> tuple:
    """The ranges as a tuple of (field, low, high), or a one-line error."""
    out = []
    for item in ranges:
        if len(item) != 3 or item[0] not in PHYSICS_FIELDS or not 0 < item[1] <= item[2]:
            raise ConfigError(f"randomisation entries are (field in {PHYSICS_FIELDS}, low > 0, "
                              f"high >= low) scales, got {tuple(item)!r}")
        out.append((str(item[0]), float(item[1]), float(item[2])))
    return tuple(out)


def scaled_physics(physics: PhysicsConfig, scales: dict) -> PhysicsConfig:
    return dataclasses.replace(physics, **{f: getattr(physics, f) * s for f, s in scales.items()})


def plant(physics: PhysicsConfig) -> Plant:
    """The plant of one physics config (compiled on the host)."""
    model = mjx.put_model(load_mjmodel(physics)[0])
    f32 = lambda x: jnp.asarray(x, jnp.float32)
    return Plant(fields={f: getattr(model, f) for f in MODEL_FIELDS},
                 ball_mass=f32(physics.ball_mass), beam_mass=f32(physics.beam_mass))


def make_bank(physics: PhysicsConfig, ranges, n: int, seed: int = 0) -> Optional[Plant]:
    """``n`` plants with every randomised field drawn uniformly in its range (a fixed
    numpy seed: the bank is part of the training config), stacked; None without ranges."""
    ranges = validate_ranges(ranges)
    if not ranges:
        return None
    if n < 1:
        raise ConfigError(f"the plant bank needs at least one plant, got {n}")
    rng = np.random.default_rng(seed)
    draws = [{f: float(rng.uniform(lo, hi)) for f, lo, hi in ranges} for _ in range(n)]
    plants = [plant(scaled_physics(physics, d)) for d in draws]
    return jax.tree_util.tree_map(lambda *x: jnp.stack([jnp.asarray(v) for v in x]), *plants)


def pick(bank: Plant, i) -> Plant:
    """Plant ``i`` of a bank (traced index)."""
    return jax.tree_util.tree_map(lambda x: x[i], bank)


def size(bank: Plant) -> int:
    return int(bank.ball_mass.shape[0])


def swap(model: mjx.Model, p: Plant) -> mjx.Model:
    """The nominal MJX model with one plant's fields."""
    return model.replace(**p.fields)
