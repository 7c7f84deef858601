"""The velocity cap |v_rz| <= v_max: one type for all its spellings, its row label and its
file slug.

Why one type: a cap is written None in configs and result files (JSON null: no cap), inf
where it is traced (a clip at +-inf is no clip, so one compiled program serves capped and
uncapped runs alike) and "none" on the command line; every conversion between them, and
the names a cap goes by in a table row and a file, are here.

The defaults live in one place each: the task's (``config.TaskConfig.v_max``, PID's
tightest cap, constants.PID_CAPS[0]) and the RL row's (constants.RL_V_MAX, the default of
``training.Variant``, the one description of an RL run).
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any, Optional

import numpy as np

NO_CAP = ("none", "null", "inf")  # how the command line (and --set) write "no cap"


class CapError(ValueError):
    """Not a velocity cap (configs report it as their ConfigError)."""


@dataclasses.dataclass(frozen=True)
class VelocityCap:
    """A velocity cap in m/s: ``value`` a positive finite number, or None for no cap."""

    value: Optional[float] = None

    def __post_init__(self):
        v = self.value
        if v is not None and not (isinstance(v, (int, float)) and not isinstance(v, bool)
                                  and math.isfinite(v) and v > 0):
            raise CapError(f"invalid cap {v!r}: v_max must be a positive number in m/s or 'none'")
        if v is not None:
            object.__setattr__(self, "value", float(v))

    @classmethod
    def parse(cls, x: Any) -> "VelocityCap":
        """A cap from any of its spellings: a VelocityCap, None, a number (inf: none), or a
        string of one ("0.3", "none", "null", "inf")."""
        if isinstance(x, cls):
            return x
        if isinstance(x, str):
            text = x.strip().lower()
            if text in NO_CAP:
                return cls(None)
            try:
                x = float(text)
            except ValueError:
                raise CapError(f"invalid cap {x!r}: v_max must be a positive number in m/s "
                               "or 'none'") from None
        if isinstance(x, (np.floating, np.integer)):
            x = float(x)
        if isinstance(x, float) and math.isinf(x) and x > 0:
            return cls(None)
        return cls(x)

    @property
    def limit(self) -> float:
        """The traced form: the bound of the clip, inf for no cap."""
        return math.inf if self.value is None else self.value

    @property
    def label(self) -> str:
        """How a table row names it: 'v_max 0.3', 'no cap'."""
        return "no cap" if self.value is None else f"v_max {self.value:g}"

    @property
    def slug(self) -> str:
        """How a file name spells it: 'vmax0.3', 'nocap'."""
        return "nocap" if self.value is None else f"vmax{self.value:g}"


def value(x: Any) -> Optional[float]:
    """The config and result-file form of a cap in any spelling: m/s, or None (no cap)."""
    return VelocityCap.parse(x).value


def limits(caps) -> np.ndarray:
    """The traced form of several caps: float32 bounds, inf for no cap."""
    return np.asarray([VelocityCap.parse(c).limit for c in caps], np.float32)
