"""``make lqr``: identify the linear model, design the LQR per cap, evaluate, write table3.

Pipeline (control/lqr.py holds the maths): closed-loop identification rollouts with the
committed PID gains plus a dither, a least-squares model in the full observation, one
discrete LQR gain per error weight, the weight picked per cap on TRAINING initial states
(a seed other than the evaluation seed, the PID search's objective), then every cap's gain
on the shared evaluation set. Gains go to experiments/configs/lqr_gains.json.
"""

from __future__ import annotations

import dataclasses
import json
import time
from pathlib import Path
from typing import Optional

import jax
import jax.numpy as jnp
import numpy as np

from .. import results
from ..config import REPO_ROOT, ConfigError, EnvConfig, EvalConfig, shown
from ..constants import LQR_ID_SEED, LQR_TUNE_SEED, PID_CAPS, RL_V_MAX, SPREAD_EVAL_SEEDS
from ..control import lqr
from ..env import BallBeamEnv
from ..evaluate import evaluate, on_other_sets, rollouts, summarize

GAINS_PATH = REPO_ROOT / "experiments" / "configs" / "lqr_gains.json"
Q_E_SCALES = (0.1, 0.3, 1.0, 3.0, 10.0, 30.0, 100.0, 300.0, 1000.0, 3000.0)


@dataclasses.dataclass(frozen=True)
class LQRPreset:
    """The design's data sizes; experiments/presets.py holds the GPU, CPU and smoke sizes."""

    id_episodes: int = 256  # identification rollouts
    id_duration_s: float = 5.0
    tune_episodes: int = 256  # initial states for picking the error weight
    dither: float = 0.5  # x a_max


def full_env(env_cfg: EnvConfig, v_max: Optional[float] = RL_V_MAX) -> BallBeamEnv:
    return BallBeamEnv(dataclasses.replace(env_cfg, task=dataclasses.replace(
        env_cfg.task, obs_mode="full", v_max=v_max)))


def identify(env_cfg: EnvConfig, pid_gains, preset: LQRPreset, id_cap: float = PID_CAPS[0]):
    """(LinearModel, info): PID (cap-0.1 gains) + dither from starts near the goal, under
    v_max id_cap; samples where the cap may have clipped the command are left out."""
    from ..control import pid
    env = full_env(env_cfg, id_cap)
    ctrl = lqr.dithered(pid.make_controller(env.cfg.task.dt), preset.dither * env.cfg.task.a_max)
    p_g = env.cfg.task.p_g
    p_b0 = jax.random.uniform(jax.random.PRNGKey(LQR_ID_SEED), (preset.id_episodes,),
                              minval=p_g - 0.1, maxval=p_g + 0.1)
    metrics, tr = rollouts(env, ctrl, pid_gains, p_b0, preset.id_duration_s)
    o, a = lqr.observations_from_traces(tr)
    valid = (metrics["FR"] == 0)[:, None] & (np.abs(tr["v_rz"]) < 0.99 * id_cap)
    if valid[:, 3:].sum() < 100:
        raise ConfigError("LQR identification: too few usable samples (terminated or capped)")
    model = lqr.fit(o, a, valid)
    return model, {"episodes": int(preset.id_episodes), "used": int((metrics["FR"] == 0).sum()),
                   "duration_s": preset.id_duration_s, "dither": preset.dither, "id_cap": id_cap,
                   "samples": model.samples, "residual_std": model.residual_std.tolist()}


def candidates(model: lqr.LinearModel, rw) -> list[tuple[float, np.ndarray]]:
    out = []
    for q in Q_E_SCALES:
        K = lqr.dlqr(model, *lqr.weights(q, rw))
        if lqr.closed_loop_radius(model, K) < 1.0:
            out.append((q, K))
    if not out:
        raise ConfigError("LQR design: no weight gives a stable identified loop")
    return out


def design(env_cfg: EnvConfig, eval_cfg: EvalConfig, preset: LQRPreset, pid_gains, log=print):
    """Gains per cap: {cap: {"K", "q_e_scale", "score"}}, plus the model and its info."""
    model, info = identify(env_cfg, pid_gains, preset)
    log(f"identified on {info['used']}/{info['episodes']} rollouts ({info['samples']} samples); "
        f"one-step residual std (e, v_b, theta, omega): "
        + ", ".join(f"{x:.2e}" for x in info["residual_std"]))
    cands = candidates(model, env_cfg.reward)
    env = full_env(env_cfg)
    tune_cfg = dataclasses.replace(eval_cfg, episodes=preset.tune_episodes, seed=LQR_TUNE_SEED)
    Ks = jnp.asarray(np.stack([K for _, K in cands for _ in PID_CAPS]), jnp.float32)
    caps = jnp.asarray([c for _ in cands for c in PID_CAPS], jnp.float32)
    per_ep, _ = evaluate(env, lqr.make_controller(), Ks, tune_cfg, batch_params=True, v_max=caps)
    scores = {}
    for i, (q, K) in enumerate(cands):
        for j, cap in enumerate(PID_CAPS):
            s = summarize({k: v[i * len(PID_CAPS) + j] for k, v in per_ep.items()})
            scores[(q, cap)] = s["SR"] - s["FR"] - 0.1 * s["CONT_s"]
    gains = {}
    for cap in PID_CAPS:
        q, K = max(cands, key=lambda c: scores[(c[0], cap)])
        gains[cap] = {"K": [float(x) for x in K], "q_e_scale": q,
                      "score": scores[(q, cap)],
                      "closed_loop_radius": lqr.closed_loop_radius(model, K)}
        log(f"  v_max {cap:g}: q_e x{q:g}, tuning score {scores[(q, cap)]:.2f}, "
            f"K = [{', '.join(f'{x:.3g}' for x in K)}]")
    return gains, model, info


def load_gains(path: Path = GAINS_PATH) -> dict[float, np.ndarray]:
    """Committed gains K per cap, with a clear error if the file is missing or corrupt."""
    return results.load_per_cap(path, "LQR gains", "make lqr",
                                lambda g: np.asarray(g["K"], np.float32))


def load_model(path: Path = GAINS_PATH) -> lqr.LinearModel:
    """The identified model of a gains file (A, B and the one-step residual std), for LQG."""
    path = Path(path)
    if not path.is_file():
        raise ConfigError(f"no LQR gains file at {shown(path)}: run `make lqr` first")
    try:
        doc = json.loads(path.read_text())
        info = doc["identification"]
        return lqr.LinearModel(A=np.asarray(doc["model"]["A"], np.float64),
                               B=np.asarray(doc["model"]["B"], np.float64),
                               residual_std=np.asarray(info["residual_std"], np.float64),
                               samples=int(info["samples"]))
    except (json.JSONDecodeError, KeyError, TypeError, ValueError) as err:
        raise ConfigError(f"corrupt LQR gains file {shown(path)}: {err}") from err


def lqr_rows(env_cfg: EnvConfig, gains: dict[float, np.ndarray], eval_cfg: EvalConfig,
             spread_seeds=SPREAD_EVAL_SEEDS):
    """Every cap's gain on the evaluation set in one batched call: (rows, traces); each row
    with its intervals over the episodes and its values on the further evaluation sets."""
    caps = sorted(gains)
    env, ctrl = full_env(env_cfg), lqr.make_controller()
    Ks, v_max = jnp.asarray(np.stack([gains[c] for c in caps])), np.asarray(caps, np.float32)
    per_ep, tr = evaluate(env, ctrl, Ks, eval_cfg, keep_traces=True, batch_params=True, v_max=v_max)
    per_ep = jax.tree_util.tree_map(np.asarray, per_ep)
    others = on_other_sets(env, ctrl, Ks, eval_cfg, spread_seeds, True, v_max)
    one = lambda m, i: {k: v[i] for k, v in m.items()}
    rows = [results.make_row(results.row_name("lqr", c, "full"), "lqr", "full", c, [0],
                             [summarize(one(per_ep, i))], episodes=[one(per_ep, i)],
                             spread={s: summarize(one(o, i)) for s, o in zip(spread_seeds, others)},
                             K=[float(x) for x in gains[c]])
            for i, c in enumerate(caps)]
    return rows, jax.tree_util.tree_map(np.asarray, tr)


def run(preset_cfg: LQRPreset, preset: str, env_cfg: EnvConfig, eval_cfg: EvalConfig,
        gains_path: Path = GAINS_PATH, table_path: Optional[Path] = None,
        fig_path: Optional[Path] = None, log=print) -> dict:
    """``make lqr``: design (``preset`` names ``preset_cfg`` in the gains file), commit the
    gains as config, then their Table III rows on the evaluation set and the figure."""
    from .pid_search import example_episode, load_gains as load_pid_gains
    table_path = table_path or results.RESULTS_DIR / "table3.json"
    t0 = time.time()
    pid_gains = load_pid_gains()[PID_CAPS[0]]
    found, model, info = design(env_cfg, eval_cfg, preset_cfg, pid_gains, log)
    prov = results.provenance({"preset": preset_cfg, "env": env_cfg, "eval": eval_cfg,
                               "q_e_scales": Q_E_SCALES}, time.time() - t0,
                              seeds=[LQR_ID_SEED, LQR_TUNE_SEED])
    results.atomic_write_json(gains_path, {
        "gains": found, "model": {"A": model.A.tolist(), "B": model.B.tolist()},
        "identification": info, "preset": preset,
        "objective": "SR% - FR% - 0.1*CONT_s on training initial states", "provenance": prov})
    rows, tr = lqr_rows(env_cfg, load_gains(gains_path), eval_cfg)
    prov = dict(prov, wall_s=round(time.time() - t0, 2))
    results.write_table(table_path, "table3", rows, eval_cfg, env_cfg.task.p_g, prov)
    if fig_path is not None:
        from .plots import timeseries
        k = example_episode(tr["e"][0])
        timeseries([(r["name"], jax.tree_util.tree_map(lambda x: x[i, k], tr))
                    for i, r in enumerate(rows)], env_cfg.task.dt, fig_path,
                   f"LQR (full observation) on evaluation episode {k}")
    log(results.format_table(rows))
    return {"rows": rows, "gains": found}
