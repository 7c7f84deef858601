"""The observation vector, field by field: the one definition of what the controllers and
the critic see (docs/task.md, the MDP), of its size, and of the actor's input subsets.

Why one module: the vector is built in one place (env.py) and read in many (the
evaluation's traces, the sensors' noise, PID's and LQR's laws, the networks' input sizes,
the export). Each of them names a field (``IDX.theta``), builds the vector from named
fields (:func:`vector`) or asks for ``SIZE``, so no other module knows a position or the
length; adding or reordering a signal is an edit here.

The actor's inputs are a :class:`Subset` of the fields, and ONE mechanism selects them,
:func:`actor_input`: the vector times the run's 0/1 mask (:meth:`Subset.mask`, traced, so
runs on different subsets train side by side in one vmapped program), then the program's
layout gathered (:meth:`Subset.indices`, static: the slots the network has). A program of
one subset has that subset as its layout; a program of several has the full vector
(:func:`layout`), each run's mask zeroing what it may not read.

Numpy and jax.numpy only (no package imports), so every module, config.py included, reads it.
"""

from __future__ import annotations

import dataclasses
from typing import Any, Iterable, NamedTuple

import jax.numpy as jnp
import numpy as np


class Fields(NamedTuple):
    """The signals of the vector, in its order (a value per field: build the vector with
    :func:`vector`, read one with :func:`fields`)."""

    e: Any  # m, p_b - p_g: the ball's error to the goal
    de: Any  # m, e_k - e_{k-1}: the error's per-step difference
    dde: Any  # m, e_k - 2 e_{k-1} + e_{k-2}: its second difference
    v_b: Any  # m/s, the ball's velocity along the beam
    theta: Any  # rad, the beam angle
    omega: Any  # rad/s, the beam's rate
    v_rz: Any  # m/s, the vertical velocity command the low level tracks
    a_prev: Any  # m/s per step, the last applied increment


NAMES: tuple[str, ...] = Fields._fields
SIZE = len(NAMES)
IDX = Fields(*range(SIZE))  # each field's position: IDX.theta == 4


def vector(f: Fields) -> jnp.ndarray:
    """The observation vector [..., SIZE] of one value (or batch) per field."""
    return jnp.stack(tuple(f), axis=-1)


def fields(obs) -> Fields:
    """Every field of an observation vector [..., SIZE] by name."""
    return Fields(*(obs[..., i] for i in range(SIZE)))


def index(*names: str) -> tuple[int, ...]:
    """The positions of named fields, in the order given."""
    return tuple(getattr(IDX, n) for n in names)


@dataclasses.dataclass(frozen=True)
class Subset:
    """A named choice of the actor's inputs: fields of the vector in the order the
    network reads them (the order is part of a trained policy: its weights follow it)."""

    name: str
    fields: tuple[str, ...]

    @property
    def indices(self) -> tuple[int, ...]:
        return index(*self.fields)

    @property
    def size(self) -> int:
        return len(self.fields)

    def mask(self) -> np.ndarray:
        """The 0/1 float32 mask [SIZE] over the vector that keeps this subset's fields."""
        m = np.zeros(SIZE, np.float32)
        m[list(self.indices)] = 1.0
        return m


FULL = Subset("full", NAMES)
PID = Subset("pid", ("e", "de", "dde"))  # PID's information: what the incremental PID reads
# The observation-subset ablation (Table III, docs/beyond.md): PID's inputs plus, in turn,
# the velocity command, the beam angle and rate, the ball velocity, then the full vector.
_VZ = Subset("pid+vz", PID.fields + ("v_rz",))
_BEAM = Subset("pid+vz+beam", _VZ.fields + ("theta", "omega"))
_VB = Subset("pid+vz+beam+vb", _BEAM.fields + ("v_b",))
ABLATION_ORDER: tuple[str, ...] = tuple(s.name for s in (PID, _VZ, _BEAM, _VB, FULL))
SUBSETS: dict[str, Subset] = {s.name: s for s in (FULL, PID, _VZ, _BEAM, _VB)}


def subset(name: str) -> Subset:
    """The subset of that name; a KeyError naming the choices otherwise."""
    try:
        return SUBSETS[name]
    except KeyError:
        raise KeyError(f"unknown actor observation {name!r}: choose one of {sorted(SUBSETS)}") from None


def layout(names: Iterable[str]) -> Subset:
    """The actor layout of a program whose runs read the subsets ``names``: their subset
    when they share one (its network has exactly those inputs), else the full vector (each
    run's mask zeroing what it may not read)."""
    distinct = set(names)
    return subset(distinct.pop()) if len(distinct) == 1 else FULL


def actor_input(seen, mask, indices):
    """The actor's input from what it is shown: one observation [SIZE] with a mask [SIZE],
    or a frame stack [K, SIZE] (newest first) with a mask [K, SIZE], frames concatenated;
    ``indices``: the program's layout (:attr:`Subset.indices`)."""
    indices = np.asarray(indices)
    if mask.ndim == 1:
        return (seen * mask)[indices]
    return (seen * mask)[:, indices].reshape(-1)
