"""The LQR design of Table III (control/lqr.py holds the maths): closed-loop identification
rollouts with the committed PID gains plus a dither, a least-squares model in the full
observation, one discrete LQR gain per error weight, the weight picked per cap on TRAINING
initial states (a seed other than the evaluation seed, the PID search's objective). The
gains and the model are committed to experiments/configs/lqr_gains.json (``make lqr``);
:func:`load_gains` and :func:`load_model` read them back (LQR's rows, LQG's design)."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from .. import paths, results
from ..cap import VelocityCap
from ..config import ConfigError, EnvConfig, EvalConfig, shown
from ..constants import LQR_ID_SEED, LQR_TUNE_SEED, PID_CAPS
from ..control import lqr, pid
from ..evaluate import evaluate, rollouts, summarize
from .envs import full_env
from .pid_search import score

GAINS_PATH = paths.LQR_GAINS
Q_E_SCALES = (0.1, 0.3, 1.0, 3.0, 10.0, 30.0, 100.0, 300.0, 1000.0, 3000.0)


@dataclasses.dataclass(frozen=True)
class LQRPreset:
    """The design's data sizes; experiments/presets.py holds the GPU, CPU and smoke sizes."""

    id_episodes: int = 256  # identification rollouts
    id_duration_s: float = 5.0
    tune_episodes: int = 256  # initial states for picking the error weight
    dither: float = 0.5  # x a_max


def identify(env_cfg: EnvConfig, pid_gains, preset: LQRPreset, id_cap: float = PID_CAPS[0]):
    """(LinearModel, info): PID (cap-0.1 gains) + dither from starts near the goal, under
    v_max id_cap; samples where the cap may have clipped the command are left out."""
    env = full_env(env_cfg, VelocityCap(id_cap))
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
            scores[(q, cap)] = score(summarize({k: v[i * len(PID_CAPS) + j]
                                                for k, v in per_ep.items()}))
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
    return results.load_per_cap(path, "LQR gains", "make lqr", row_gains)


def row_gains(row: dict) -> np.ndarray:
    """The gain K of a gains file's entry or of an LQR result row (its "K")."""
    return np.asarray(row["K"], np.float32)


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
