"""One setting of how the physics is computed, as the profile (bench --profile) and the
fidelity check (make solver-fidelity) compare them: the constraint solver's iteration
limits, the low-level loop unrolled or not, and MJX's small linear algebra through the
library or as straight-line code. Each changes speed; only rounding may change with them,
which the fidelity check measures against the tables before one becomes the default.

Written ``4/4``, ``1/1u`` (u: unrolled, ``physics.unroll_substeps``), ``1/1us`` (s: the
straight-line Cholesky, ``physics.small_linalg``). Files record a setting as a list
``[iterations, ls_iterations, unrolled, small_linalg]``; lists of three, written before the
linear algebra was a choice, ran through the library. "Limits", never "caps": a cap is the
velocity cap (cap.py).
"""

from __future__ import annotations

import dataclasses
import re

from ..config import ConfigError, PhysicsConfig

_PATTERN = re.compile(r"^(\d+)/(\d+)(u?)(s?)$")


@dataclasses.dataclass(frozen=True)
class Setting:
    iterations: int
    ls_iterations: int
    unrolled: bool
    small_linalg: bool = False

    @property
    def name(self) -> str:
        return (f"{self.iterations}/{self.ls_iterations}" + ("u" if self.unrolled else "")
                + ("s" if self.small_linalg else ""))

    @property
    def label(self) -> str:
        return (f"{self.iterations}/{self.ls_iterations}" + (" unrolled" if self.unrolled else "")
                + (", straight-line Cholesky" if self.small_linalg else ""))

    def edit(self, physics: PhysicsConfig) -> PhysicsConfig:
        """``physics`` computed this way."""
        return dataclasses.replace(physics, solver_iterations=self.iterations,
                                   ls_iterations=self.ls_iterations,
                                   unroll_substeps=self.unrolled, small_linalg=self.small_linalg)

    def as_list(self) -> list:
        return [self.iterations, self.ls_iterations, self.unrolled, self.small_linalg]

    @classmethod
    def from_list(cls, values) -> "Setting":
        """From a file's list (three elements: the library's linear algebra)."""
        it, ls, unrolled, *rest = values
        return cls(int(it), int(ls), bool(unrolled), bool(rest[0]) if rest else False)


def parse(text: str) -> tuple[Setting, ...]:
    """``"4/4, 1/1us"`` -> (Setting(4, 4, False, False), Setting(1, 1, True, True))."""
    found = [_PATTERN.match(part.strip()) for part in str(text).split(",")]
    if not found or any(m is None or min(int(m[1]), int(m[2])) < 1 for m in found):
        raise ConfigError("--solver-limits: want iterations/line-search pairs like 4/4,1/1u,1/1us "
                          f"(u: unrolled, s: straight-line Cholesky), got {text!r}")
    return tuple(Setting(int(m[1]), int(m[2]), bool(m[3]), bool(m[4])) for m in found)
