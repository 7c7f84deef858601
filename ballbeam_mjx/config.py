"""The task's configs: physics, the SE(3) controller, the MDP, the reward and the
evaluation protocol (docs/task.md says where each number comes from).

Every other config lives beside the code it drives, and only there:

* ``train``: RPO's hyperparameters, rpo.TrainConfig (stock Brax PPO's, derived from its
  defaults: experiments/brax_ppo.BraxPPOConfig);
* the PID gain search, design/pid_search.SearchConfig (the filtered PID's,
  design/sensor_noise.FilteredSearchConfig; Table V's sensing, sensor_noise.SensingPreset);
* the LQR design, design/lqr_design.LQRPreset;
* the sensors' noise and filter constants, sensing.py; the paper's caps and seeds,
  constants.py; the sizes of every job (cpu, gpu, smoke), experiments/presets.py;
* where committed files are, paths.py.

Configs are frozen dataclasses: hashable (so they can be static arguments of jitted
functions), printable into result files, and overridable from the command line with
``--set section.field=value`` (see :func:`apply_overrides`). Each field's doc is the
comment on its line, or the comment lines just above it; ``--set help`` lists them
(:func:`describe`).
"""

from __future__ import annotations

import ast
import dataclasses
import inspect
import io
import json
import math
import textwrap
import tokenize
from pathlib import Path
from typing import Any, NamedTuple, Optional

from . import observation
from .cap import CapError, VelocityCap
from .constants import EVAL_SEED, PID_CAPS
from .paths import DEFAULT_MJCF, REPO_ROOT


class ConfigError(ValueError):
    """A bad option value or out-of-range physics: reported as one line by the CLI."""


@dataclasses.dataclass(frozen=True)
class PhysicsConfig:
    """The physical system (docs/task.md, physics defaults). The code edits the MjModel to match."""

    mjcf_path: str = str(DEFAULT_MJCF)  # the MJCF model the code edits to these numbers
    pivot_height: float = 1.0  # m
    beam_length: float = 1.0  # m
    beam_mass: float = 0.2  # kg
    ball_radius: float = 0.02  # m
    ball_mass: float = 0.05  # kg; rolling: armature 2/5 m on the slide joint
    rope_length: float = 0.5  # m, tendon range upper limit (one-sided)
    drone_mass: float = 0.716  # kg (AscTec Hummingbird with rotors)
    drone_inertia: tuple[float, float, float] = (0.007, 0.007, 0.012)  # kg m^2
    arm_length: float = 0.17  # m, "+" layout
    thrust_coeff: float = 8.54858e-6  # N / (rad/s)^2
    moment_coeff: float = 0.016  # m, yaw moment per newton of thrust
    max_rotor_speed: float = 838.0  # rad/s -> 6.0 N per rotor
    tau_up: float = 0.0125  # s, rotor lag when spinning up
    tau_down: float = 0.025  # s, rotor lag when spinning down
    gravity: float = 9.81  # m/s^2
    physics_dt: float = 1.0 / 180.0  # s, MuJoCo timestep (<= the low-level period)
    # Constraint solver (Newton) iteration limits. With one rope constraint Newton converges in
    # one iteration: at 1/1 (with the substeps unrolled) every Table I row re-evaluates inside
    # its interval and every sim2sim row against MuJoCo's C engine holds as at 4/4 and at
    # MuJoCo's defaults (100/50, still an option: --set physics.solver_iterations=100 --set
    # physics.ls_iterations=50), at about twice 4/4's speed (`make solver-fidelity`,
    # experiments/results/solver_fidelity.json; PERF.md).
    solver_iterations: int = 1
    ls_iterations: int = 1  # the Newton solver's line-search iteration limit (as above)
    # The 3 low-level periods (and their physics substeps) as straight-line code instead
    # of a loop: on a GPU every loop iteration is a separate launch, unrolled the step is
    # one sequence of kernels (a larger program: longer compile). Same arithmetic. None:
    # unrolled on an accelerator, a loop on the CPU, where loops cost nothing
    # (env.unrolled).
    unroll_substeps: Optional[bool] = None
    # MJX's Cholesky factorisations and solves of its 8 x 8 matrices (the inertia, the
    # Newton Hessian) as straight-line code that XLA fuses (small_linalg.py) instead of
    # one LAPACK / cuSOLVER call each; the same arithmetic to float rounding. On a GPU:
    # fewer kernels, 1.4-1.7x the large batch (PERF.md). None: the library everywhere
    # (env.straight_line_linalg), until the committed GPU tables are made with it.
    small_linalg: Optional[bool] = None

    @property
    def max_thrust(self) -> float:
        return self.thrust_coeff * self.max_rotor_speed**2

    def validate(self) -> None:
        positive = ("pivot_height", "beam_length", "beam_mass", "ball_radius", "ball_mass",
                    "rope_length", "drone_mass", "arm_length", "thrust_coeff",
                    "max_rotor_speed", "tau_up", "tau_down", "gravity", "physics_dt")
        for name in positive:
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
                raise ConfigError(f"physics.{name} must be a positive finite number, got {value!r}")
        if any(not (i > 0) for i in self.drone_inertia) or len(self.drone_inertia) != 3:
            raise ConfigError(f"physics.drone_inertia must be 3 positive numbers, got {self.drone_inertia!r}")
        if self.solver_iterations < 1 or self.ls_iterations < 1:
            raise ConfigError("physics.solver_iterations and physics.ls_iterations must be >= 1")
        if self.moment_coeff < 0:
            raise ConfigError(f"physics.moment_coeff must be >= 0, got {self.moment_coeff}")
        if self.physics_dt > 1.0 / 180.0 + 1e-12:
            raise ConfigError(f"physics.physics_dt must be <= 1/180 s, got {self.physics_dt}")
        hover = (self.drone_mass + 0.5 * self.beam_mass + self.ball_mass) * self.gravity
        if 4 * self.max_thrust < 1.2 * hover:
            raise ConfigError(
                f"physics: 4 rotors give {4 * self.max_thrust:.2f} N, too little to lift the "
                f"{hover:.2f} N load with margin")
        if not Path(self.mjcf_path).is_file():
            raise ConfigError(f"physics.mjcf_path: no MJCF file at {shown(self.mjcf_path)}")


@dataclasses.dataclass(frozen=True)
class GeometricConfig:
    """SE(3) geometric velocity controller gains (Lee, Leok, McClamroch 2010), 180 Hz.

    Translational gains are accelerations per unit error (RotorS style: multiplied by the
    mass inside); attitude and rate gains act as torques (OmniDrones style).
    """

    kx_xy: float = 6.0  # 1/s^2, x/y position hold over the beam tip
    kv_xy: float = 4.0  # 1/s, x/y velocity damping
    kv_z: float = 16.0  # 1/s, vertical velocity tracking
    ki_z: float = 12.0  # 1/s^2, integral of the vertical velocity error (rope load)
    k_att: tuple[float, float, float] = (0.7, 0.7, 0.035)  # N m / rad
    k_rate: tuple[float, float, float] = (0.1, 0.1, 0.025)  # N m s / rad
    max_tilt: float = 0.6  # rad, limit on the commanded tilt of the thrust vector
    integrator_limit: float = 0.5  # m (integral of velocity error), anti-windup


@dataclasses.dataclass(frozen=True)
class TaskConfig:
    """The high-level MDP (docs/task.md, hierarchy and MDP)."""

    p_g: float = 0.5  # m, goal position on the beam
    high_level_hz: float = 60.0  # Hz, the controller's rate (RL or PID: one action a step)
    low_level_hz: float = 180.0  # Hz, the SE(3) geometric controller's rate
    # m/s velocity cap, None = no cap (cap.VelocityCap: --set task.v_max=none, inf or 0.3);
    # the task's default, PID's tightest cap (the RL row's: training.Variant)
    v_max: Optional[float] = dataclasses.field(default=PID_CAPS[0],
                                               metadata={"parse": lambda t: VelocityCap.parse(t).value})
    a_max: float = 0.05  # m/s per 60 Hz step: the bound on |a| for every controller
    velocity_mode: str = "integrated"  # "integrated" (v_k = v_{k-1} + a) or "measured"
    obs: str = "full"  # the actor's observation: a subset of observation.SUBSETS ("full", "pid", ...)
    theta_max: float = 0.3  # rad, termination
    episode_s: float = 5.0  # training episode length
    init_low: float = 0.05  # m, ball initial position range
    init_high: float = 0.95  # m, its upper end
    init_outside_goal: bool = False  # draw the ball outside |e| < e_goal (curriculum)
    e_goal: float = 0.05  # m, goal neighbourhood for r_goal

    @property
    def n_low(self) -> int:
        return int(round(self.low_level_hz / self.high_level_hz))

    @property
    def dt(self) -> float:
        return 1.0 / self.high_level_hz

    @property
    def episode_steps(self) -> int:
        return int(round(self.episode_s * self.high_level_hz))

    def validate(self, physics: PhysicsConfig) -> None:
        if self.obs not in observation.SUBSETS:
            raise ConfigError(f"task.obs must be one of {sorted(observation.SUBSETS)}, got {self.obs!r}")
        if self.velocity_mode not in ("integrated", "measured"):
            raise ConfigError(
                f"task.velocity_mode must be 'integrated' or 'measured', got {self.velocity_mode!r}")
        try:
            VelocityCap.parse(self.v_max)
        except CapError as err:
            raise ConfigError(f"task.v_max: {err}") from None
        if not self.a_max > 0:
            raise ConfigError(f"task.a_max must be positive, got {self.a_max!r}")
        if not (0.0 < self.p_g < physics.beam_length):
            raise ConfigError(
                f"task.p_g must lie on the beam, in (0, {physics.beam_length}) m, got {self.p_g!r}")
        if not (0.0 <= self.init_low < self.init_high <= physics.beam_length):
            raise ConfigError(
                f"task.init_low/init_high must satisfy 0 <= low < high <= beam length, got "
                f"{self.init_low!r}, {self.init_high!r}")
        if not (0 < self.theta_max < 1.5):
            raise ConfigError(f"task.theta_max must be in (0, 1.5) rad, got {self.theta_max!r}")
        ratio = self.low_level_hz / self.high_level_hz
        if self.high_level_hz <= 0 or abs(ratio - round(ratio)) > 1e-9 or round(ratio) < 1:
            raise ConfigError("task.low_level_hz must be a whole multiple of task.high_level_hz")
        sub = (1.0 / self.low_level_hz) / physics.physics_dt
        if abs(sub - round(sub)) > 1e-6:
            raise ConfigError("physics.physics_dt must divide the low-level period 1/low_level_hz")
        if not self.episode_s > 0:
            raise ConfigError(f"task.episode_s must be positive, got {self.episode_s!r}")
        if not self.e_goal > 0:
            raise ConfigError(f"task.e_goal must be positive, got {self.e_goal!r}")


@dataclasses.dataclass(frozen=True)
class RewardConfig:
    """Reward weights (docs/task.md, the MDP); the paper does not state them, these are ours."""

    k1: float = 4.0  # e^2
    k2: float = 1.0  # v_b^2
    k3: float = 0.5  # v_rz^2
    k4: float = 20.0  # a^2
    # The step cost -(r_object + r_control) counts at most cost_cap, and the failure penalty
    # is at least cost_cap / (1 - gamma) (checked where gamma is known: rpo.make_trainer),
    # so ending an episode early never pays BY CONSTRUCTION: the discounted cost of every
    # step still to come is below k5. Without the cap a step far from the goal costs up to
    # about 1.2 (k1 e^2 at |e| = 0.5 m plus the control terms), staying about 120 > k5, and a
    # policy that cannot steer (PID's inputs under sensor noise) learns to drop the ball.
    cost_cap: float = 1.0
    k5: float = 100.0  # failure penalty
    k6: float = 10.0  # |v_b| decay of the goal bonus
    c: float = 2.0  # goal bonus at e = 0
    c_min: float = 0.5  # goal bonus at |e| = e_goal


@dataclasses.dataclass(frozen=True)
class EvalConfig:
    """The evaluation protocol (docs/task.md, evaluation)."""

    episodes: int = 1000  # evaluation episodes, each from its own random start
    duration_s: float = 10.0  # s, each episode's length
    seed: int = EVAL_SEED  # the evaluation set's seed (constants.py): every row's starts
    success_tol: float = 0.01  # m, SR threshold on |e| at the end
    settle_tol: float = 0.02  # m, CONT/CLIT zone

    def validate(self) -> None:
        if self.episodes < 1:
            raise ConfigError(f"eval.episodes must be >= 1, got {self.episodes}")
        if not self.duration_s > 0:
            raise ConfigError(f"eval.duration_s must be positive, got {self.duration_s}")


@dataclasses.dataclass(frozen=True)
class EnvConfig:
    physics: PhysicsConfig = PhysicsConfig()
    geometric: GeometricConfig = GeometricConfig()
    task: TaskConfig = TaskConfig()
    reward: RewardConfig = RewardConfig()

    def validate(self) -> "EnvConfig":
        self.physics.validate()
        self.task.validate(self.physics)
        return self


def to_dict(cfg: Any) -> Any:
    """A JSON-ready dict of a (nested) config dataclass. Paths inside the repository are
    written relative to it, so result files do not depend on where it was cloned."""
    if isinstance(cfg, (str, Path)) and Path(cfg).is_absolute():
        try:
            return Path(cfg).relative_to(REPO_ROOT).as_posix()
        except ValueError:
            return str(cfg)
    if dataclasses.is_dataclass(cfg):
        return {f.name: to_dict(getattr(cfg, f.name)) for f in dataclasses.fields(cfg)}
    if isinstance(cfg, dict):
        return {str(k): to_dict(v) for k, v in cfg.items()}
    if isinstance(cfg, (tuple, list)):
        return [to_dict(v) for v in cfg]
    return cfg


def shown(path: Any) -> str:
    """``path`` as messages and logs print it: relative to the repository when it lies
    inside it (a log then names no folder of the machine it ran on), else as given."""
    p = Path(path)
    if p.is_absolute():
        for q in (p, p.resolve()):
            try:
                return q.relative_to(REPO_ROOT).as_posix() or "."
            except ValueError:
                pass
    return str(path)


def _field_value(obj: Any, name: str, text: str, where: str) -> Any:
    """``text`` as the value of ``obj``'s field ``name``: by the field's own parser where it
    has one (its metadata's "parse": the velocity cap), else by the current value's type."""
    parse = next(f for f in dataclasses.fields(obj) if f.name == name).metadata.get("parse")
    if parse is None:
        return _parse_value(text, getattr(obj, name), where)
    try:
        return parse(text)
    except ValueError as err:
        raise ConfigError(f"{where}: {err}") from None


def _parse_value(text: str, current: Any, where: str) -> Any:
    if text.lower() in ("none", "null"):
        return None
    try:
        value = json.loads(text)
    except json.JSONDecodeError:
        value = text
    if isinstance(current, bool):
        if not isinstance(value, bool):
            raise ConfigError(f"{where} must be true or false, got {text!r}")
        return value
    if current is None and isinstance(value, bool):  # an Optional[bool] field left at None
        return value
    if isinstance(current, (int, float)) or current is None:
        if isinstance(value, (int, float)) and not isinstance(value, bool):
            return type(current)(value) if isinstance(current, (int, float)) else value
        if current is None and isinstance(value, str):
            return value
        raise ConfigError(f"{where} must be a number, got {text!r}")
    if isinstance(current, tuple):
        if not isinstance(value, list):
            raise ConfigError(f"{where} must be a list like [1, 2, 3], got {text!r}")
        return tuple(value)
    return value


class Override(NamedTuple):
    """One ``--set section.field=value``, parsed: the path of field names and the value's
    text (converted by the field it lands on, :func:`apply_overrides`)."""

    keys: tuple[str, ...]
    text: str

    def __str__(self) -> str:
        return f"{'.'.join(self.keys)}={self.text}"

    def within(self, section: str) -> Optional["Override"]:
        """This override relative to ``section`` (its first key), or None outside it."""
        return Override(self.keys[1:], self.text) if self.keys[0] == section else None


def parse_overrides(items) -> tuple[Override, ...]:
    """``section.field=value`` strings (or Overrides) as Overrides."""
    out = []
    for item in items:
        if isinstance(item, Override):
            out.append(item)
            continue
        if "=" not in item:
            raise ConfigError(f"override {item!r} is not of the form section.field=value")
        path, text = item.split("=", 1)
        keys = path.strip().split(".")
        out.append(Override(tuple(keys), text.strip()))
    return tuple(out)


def apply_overrides(cfg: Any, overrides) -> Any:
    """Apply ``section.field=value`` strings (or parsed Overrides) to a nested frozen dataclass."""
    for o in parse_overrides(overrides):
        cfg = _replace_path(cfg, list(o.keys), o.text, ".".join(o.keys))
    return cfg


def _replace_path(obj: Any, keys: list[str], text: str, path: str) -> Any:
    names = {f.name for f in dataclasses.fields(obj)}
    if keys[0] not in names:
        raise ConfigError(f"unknown option {path!r}: {keys[0]!r} is not one of {sorted(names)}")
    current = getattr(obj, keys[0])
    if len(keys) == 1:
        if dataclasses.is_dataclass(current):
            raise ConfigError(f"option {path!r} names a section, not a field")
        return dataclasses.replace(obj, **{keys[0]: _field_value(obj, keys[0], text, path)})
    if not dataclasses.is_dataclass(current):
        raise ConfigError(f"unknown option {path!r}: {keys[0]!r} has no fields")
    return dataclasses.replace(obj, **{keys[0]: _replace_path(current, keys[1:], text, path)})


# ---- each field's doc: `--set help` ------------------------------------------------------
def field_docs(cls: type) -> dict[str, str]:
    """{field: its doc} of a config dataclass, read from its source as CleanRL's Args are
    read: the comment on the field's line(s), else the comment lines just above it, as
    one line ("" where there is none)."""
    src = textwrap.dedent(inspect.getsource(cls))
    comments = {t.start[0]: t.string.lstrip("#").strip()
                for t in tokenize.generate_tokens(io.StringIO(src).readline)
                if t.type == tokenize.COMMENT}
    lines, docs = src.splitlines(), {}
    for node in ast.parse(src).body[0].body:
        if not (isinstance(node, ast.AnnAssign) and isinstance(node.target, ast.Name)):
            continue
        text = [comments[i] for i in range(node.lineno, node.end_lineno + 1) if i in comments]
        above = node.lineno - 1
        while not text and above in comments and lines[above - 1].lstrip().startswith("#"):
            above -= 1
        text = text or [comments[i] for i in range(above + 1, node.lineno)]
        docs[node.target.id] = " ".join(text)
    return docs


def describe(sections: dict[str, type]) -> list[str]:
    """One line per ``section.field`` of ``sections`` ({section: config class}): the
    field, its default and its doc (:func:`field_docs`)."""
    out = []
    for section, cls in sections.items():
        docs = field_docs(cls)
        for f in dataclasses.fields(cls):
            default = f.default_factory() if f.default is dataclasses.MISSING else f.default
            out.append(f"{section}.{f.name} = {json.dumps(to_dict(default))}  # {docs.get(f.name, '')}")
    return out
