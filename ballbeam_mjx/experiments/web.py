"""``make web``'s data: what the browser page (web/, docs/web.md) needs to run the task in
MuJoCo's WebAssembly build, and the C-engine references its test is held to.

Why a JavaScript port and not one ONNX graph per controller: the SE(3) controller must run
between MuJoCo steps in the browser, so a graph could hold only pieces of the hierarchy
anyway, and the pieces are a few lines each (web/control.js). The port reads every number
from the files written here (GeoParams, the task's constants, PID's committed gains, the
policy's arrays as ``export.policy_arrays`` gives them), so nothing is typed in twice, and
tests/test_web.py holds each function of it to the JAX one on states recorded from a C-engine
rollout (1e-5).

Files written into ``web/gen/`` (not committed; ``make web`` writes them):

- ``model.json``: the MJCF's path and every MjModel field (and option) that model.py writes
  differently from a plain compile of the XML, so the page's model equals ``env.mj_model``;
- ``controllers.json``: the task, the SE(3) controller's parameters, PID's gains per cap,
  the RL policy's arrays, the success criterion;
- ``reference.json``: RL and PID (v_max 0.5) from START_P_B for DURATION_S in MuJoCo's C
  engine with the library's JAX hierarchy (sim2sim's host functions), their e traces and
  final errors; with provenance.
"""

from __future__ import annotations

import argparse
import base64
import dataclasses
import json
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import mujoco
import numpy as np

from .. import registry, results
from ..cap import VelocityCap
from ..config import REPO_ROOT, ConfigError, EnvConfig, EvalConfig, shown
from ..constants import PID_CAPS, RL_V_MAX
from ..design.controllers import POLICY_PATH, load
from ..design.pid_search import GAINS_PATH as PID_GAINS_PATH
from ..env import BallBeamEnv
from . import sim2sim
from ..export import policy_arrays
from ..observation import IDX, NAMES

GEN_DIR = REPO_ROOT / "web" / "gen"
START_P_B = 0.2  # m: the browser test's fixed start (ball at rest, level beam, hover)
DURATION_S = 10.0  # s: one evaluation episode
PID_WEB_CAP = RL_V_MAX  # the PID the reference and the test run: the RL row's cap
# The page and its test agree with the C engine when the final ball errors differ by no
# more than the distance at which sim2sim counts two error traces as apart.
FINAL_E_TOL_M = sim2sim.DRIFT_TOL_M


# ---- the model --------------------------------------------------------------------------
def _arrays(obj) -> dict:
    out = {}
    for name in dir(obj):
        if name.startswith("_"):
            continue
        try:
            value = getattr(obj, name)
        except Exception:  # some attributes only exist for some models
            continue
        if isinstance(value, np.ndarray) and value.dtype.kind in "fiu":
            out[name] = value
    return out


def model_patch(env: BallBeamEnv) -> dict:
    """Every numeric field of env.mj_model (and of its options) that differs from the
    plain compile of its XML: what the page writes into its own compile of that XML."""
    plain = mujoco.MjModel.from_xml_path(env.cfg.physics.mjcf_path)
    fields = {}
    for name, value in _arrays(env.mj_model).items():
        ref = getattr(plain, name)
        if value.shape != ref.shape:
            raise ValueError(f"model field {name} changed shape: {ref.shape} -> {value.shape}")
        if not np.array_equal(value, ref):
            fields[name] = value.reshape(-1).tolist()
    opt = {}
    for name in ("timestep", "iterations", "ls_iterations", "gravity", "integrator"):
        value, ref = getattr(env.mj_model.opt, name), getattr(plain.opt, name)
        if not np.array_equal(value, ref):
            opt[name] = np.asarray(value).tolist()
    xml = Path(env.cfg.physics.mjcf_path).resolve().relative_to(REPO_ROOT)
    return {"xml": str(xml), "fields": fields, "opt": opt, "mujoco": mujoco.__version__}


# ---- the controllers ----------------------------------------------------------------------
def _tolist(tree) -> dict:
    return {f.name: np.asarray(getattr(tree, f.name)).tolist() for f in dataclasses.fields(tree)}


def _task(env: BallBeamEnv, ev: EvalConfig) -> dict:
    task, phys = env.cfg.task, env.cfg.physics
    if task.velocity_mode == "measured":
        raise ConfigError("the web page integrates the commanded velocity, not the measured one")
    return {"high_level_hz": task.high_level_hz, "n_low": env.n_low, "n_sub": env.n_sub,
            "a_max": task.a_max, "theta_max": task.theta_max, "beam_length": phys.beam_length,
            "p_g": task.p_g, "gravity": phys.gravity, "ball_mass": phys.ball_mass,
            "beam_mass": phys.beam_mass, "duration_s": ev.duration_s,
            "success_tol": ev.success_tol, "settle_tol": ev.settle_tol,
            "tip_xy": np.asarray(env.tip_xy).tolist(), "obs_names": list(NAMES),
            "indices": dataclasses.asdict(env.idx)}


def _packed(a) -> dict:
    """A float32 array as base64 of its little-endian bytes: exact, and a quarter of the
    size of its values as JSON text (the policy's kernels are most of what the page loads)."""
    a = np.ascontiguousarray(a, "<f4")
    return {"shape": list(a.shape), "float32_base64": base64.b64encode(a.tobytes()).decode()}


def controllers(ev: EvalConfig = EvalConfig(), policy_path: Path = POLICY_PATH,
                pid_gains_path: Path = PID_GAINS_PATH) -> dict:
    """controllers.json: everything web/control.js reads."""
    c = load(registry.SIM2SIM, policy_path, {"pid": pid_gains_path})
    env = c.rl_env
    if c.rl_env.cfg.task.obs != "full" or np.ndim(c.rl_params[2]) != 2:  # [seeds, SIZE]
        raise ConfigError(f"the web page runs a memoryless full-observation policy, not "
                          f"{policy_path.name}")
    one = jax.tree_util.tree_map(lambda x: x[0], c.rl_params)
    layers = ("kernel_", "bias_")
    arrays = {k: (_packed(v) if k.startswith(layers) else
                  np.asarray(v).tolist() if np.asarray(v).dtype.kind in "fiu" else None)
              for k, v in policy_arrays(env, one).items()}
    return {"task": _task(env, ev), "geo": _tolist(env.geo),
            "rl": {"v_max": VelocityCap.parse(env.cfg.task.v_max).limit, "seed": c.rl_seeds[0],
                   "source": policy_path.name,
                   "policy": {k: v for k, v in arrays.items() if v is not None}},
            "pid": {"caps": {str(cap): _tolist(c.gains["pid"][cap]) for cap in PID_CAPS
                             if cap in c.gains["pid"]}, "default_cap": PID_WEB_CAP},
            "start": {"p_b": START_P_B}, "table1": table1_rows()}


def table1_rows(path: Path = results.RESULTS_DIR / "table1.json") -> list:
    """Table I's PID rows and its RL row (means), for the page to show beside what it runs."""
    if not path.is_file():
        raise ConfigError(f"no {shown(path)}: run `make tune-pid` and `make train`")
    names = {results.RowKey.of("pid", "pid", c).label for c in PID_CAPS}
    names.add(results.RowKey.of("rl", "full", RL_V_MAX).label)
    return [{"name": r["name"], "controller": r["controller"], "v_max": r["v_max"],
             **{k: r[k]["mean"] for k in results.METRIC_KEYS}}
            for r in json.loads(path.read_text())["rows"] if r["name"] in names]


# ---- the C-engine references and the recorded states ---------------------------------------
def groups(env_cfg: EnvConfig = EnvConfig(), policy_path: Path = POLICY_PATH,
           pid_gains_path: Path = PID_GAINS_PATH) -> dict:
    """{"rl": the policy's first seed at its cap, "pid": PID at PID_WEB_CAP} as sim2sim
    groups (one run each)."""
    c = load(registry.SIM2SIM, policy_path, {"pid": pid_gains_path})
    return {"rl": sim2sim.rl_group(c, 1),
            "pid": sim2sim.entry_group(env_cfg, "pid", c.gains["pid"], (PID_WEB_CAP,))}


def _leaves(name: str, cstate) -> list:
    """The controller state as web/control.js keeps it: PID [e1, e2], the policy []."""
    return [] if name == "rl" else [float(np.asarray(x).reshape(())) for x in
                                    jax.tree_util.tree_leaves(cstate)]


def _flat(x) -> list:
    return np.asarray(x, np.float64).reshape(-1).tolist()


def recorded_rollout(name: str, group: sim2sim.Group, p_b: float, duration_s: float,
                     settle_tol: float) -> dict:
    """sim2sim.c_rollout's loop for one episode from ``p_b``, recording the inputs and
    outputs of every call to the JAX hierarchy: the states the port is held to."""
    env = group.env
    start, decide, low, observe = sim2sim.host_fns(env, group.controller, settle_tol)
    init = jax.vmap(lambda p: env.reset_to(p))(jnp.asarray([p_b], jnp.float32))
    params, v_max = group.params, jnp.asarray(group.v_max, jnp.float32)
    hs = start(params, init, v_max)
    plant = sim2sim.Plant(env, init, 1)
    rec = {"decide": [], "low": [], "observe": [], "start": {
        "full_obs": _flat(hs.full_obs), "cstate": _leaves(name, hs.cstate),
        "int_vz": _flat(hs.geo.int_vz), "rotor_speed": _flat(hs.geo.rotor_speed),
        "ctrl": _flat(init.data.ctrl)}}
    e = [float(hs.full_obs[0, 0, IDX.e])]
    for k in range(1, int(round(duration_s * env.cfg.task.high_level_hz)) + 1):
        a, v_cmd, cstate_new = decide(params, hs, plant.measure()[1])
        rec["decide"].append({"full_obs": _flat(hs.full_obs), "cstate": _leaves(name, hs.cstate),
                              "v_cmd": _flat(hs.v_cmd), "v_max": _flat(hs.v_max), "a": _flat(a),
                              "v_cmd_new": _flat(v_cmd), "cstate_new": _leaves(name, cstate_new)})
        active = ~np.asarray(hs.done).reshape(-1)
        geo = hs.geo
        for _ in range(env.n_low):
            drone = plant.drone()
            thrusts, geo_new = low(geo, *drone, v_cmd)
            rec["low"].append({"int_vz": _flat(geo.int_vz), "rotor_speed": _flat(geo.rotor_speed),
                               "pos": _flat(drone[0]), "vel": _flat(drone[1]),
                               "rot": _flat(drone[2]), "omega": _flat(drone[3]),
                               "v_cmd": _flat(v_cmd), "thrusts": _flat(thrusts),
                               "int_vz_new": _flat(geo_new.int_vz),
                               "rotor_speed_new": _flat(geo_new.rotor_speed)})
            geo = geo_new
            plant.step(np.asarray(thrusts), active)
        meas = plant.measure()[0]
        rec["observe"].append({"meas": [_flat(m)[0] for m in meas], "e1": _flat(hs.e1),
                               "e2": _flat(hs.e2), "p_g": _flat(hs.p_g), "a": _flat(a),
                               "v_cmd": _flat(v_cmd)})
        hs = observe(hs, np.int32(k), a, v_cmd, cstate_new, geo, meas)
        rec["observe"][-1].update(full_obs=_flat(hs.full_obs), done=bool(np.asarray(hs.done)))
        e.append(float(hs.full_obs[0, 0, IDX.e]))
    return {"p_b": p_b, "v_max": float(group.v_max[0]), "e": e, "final_e": e[-1],
            "terminated": bool(np.asarray(hs.done)), "records": rec}


def reference(env_cfg: EnvConfig = EnvConfig(), ev: EvalConfig = EvalConfig(),
              policy_path: Path = POLICY_PATH, pid_gains_path: Path = PID_GAINS_PATH) -> dict:
    """reference.json: RL and PID from START_P_B in the C engine, with recorded states."""
    t0 = time.time()
    gs = groups(env_cfg, policy_path, pid_gains_path)
    runs = {name: recorded_rollout(name, g, START_P_B, DURATION_S, ev.settle_tol)
            for name, g in gs.items()}
    return {"start_p_b": START_P_B, "duration_s": DURATION_S, "final_e_tol_m": FINAL_E_TOL_M,
            "engine": f"mujoco.mj_step {mujoco.__version__} (C, float64)", "runs": runs,
            "provenance": results.provenance(
                {"policy": str(policy_path), "pid_gains": str(pid_gains_path),
                 "start_p_b": START_P_B, "duration_s": DURATION_S}, time.time() - t0,
                seeds=gs["rl"].rows[0].seeds)}


def write_all(out_dir: Path = GEN_DIR, with_reference: bool = True) -> list[Path]:
    """model.json, controllers.json and (with_reference) reference.json into out_dir."""
    env_cfg, ev = EnvConfig(), EvalConfig()
    docs = {"model.json": model_patch(BallBeamEnv(env_cfg)), "controllers.json": controllers(ev)}
    if with_reference:
        docs["reference.json"] = reference(env_cfg, ev)
    paths = []
    try:
        for name, doc in docs.items():
            # compact: the page fetches these (docs/web.md has their sizes)
            body = json.dumps(doc, separators=(",", ":"))
            results.atomic_write_bytes(Path(out_dir) / name, (body + "\n").encode())
            paths.append(Path(out_dir) / name)
    except OSError as err:
        raise ConfigError(f"cannot write into --out-dir {out_dir}: {err.strerror or err}") from err
    return paths


def add_parser(sub, common) -> None:
    p = sub.add_parser("web-export", help="the web page's model, controllers and C-engine "
                                          "references -> web/gen/ (docs/web.md)")
    common(p)
    p.add_argument("--out-dir", default=str(GEN_DIR), help="output folder (default web/gen)")
    p.add_argument("--no-reference", action="store_true",
                   help="skip the C-engine reference rollouts (what `make web` needs only)")
    p.set_defaults(func=cmd_web_export)


def cmd_web_export(args: argparse.Namespace, settings=None) -> None:
    """The committed policy and gains at the default config define the page."""
    for path in write_all(Path(args.out_dir), not args.no_reference):
        print(f"wrote {shown(path)}")
