"""``make sensing``: Table V, controllers designed for sensor noise (docs/beyond.md; CPU part).

Design (design/sensor_noise.py), on TRAINING initial states under the sensors at noise x1
(sensing.NOISE_STD): PID with a filtered derivative, its (Kp, Ti, Td, Tf, Te) searched per
cap by the PID gain search, and LQG, Table III's LQR gain per cap on a steady-state Kalman
filter of the identified model.

RL designed for noise (presets with a training config: gpu, smoke): the full-observation
and the PID-input actor, each without and with memory (its last MEMORY observations),
trained through the sensors (noise scale ~ U[0, 3] per episode) on randomised plants
(ball and beam mass +-30%, rope +-20%), the critic on the clean true state; all variants
x seeds in one vmapped program (training.train), one policy file per variant. Without a
training config the committed policy files are evaluated.

Evaluation: every controller (PID as committed, filtered PID, LQR, LQG, the committed
full-observation RL policy, the noise-trained RL) at noise x0, x0.3, x1, x3 and x1 with
one step of latency, on the evaluation set, the same noise draws for every controller
(sensing.noise_keys), SR on the true e. All controllers and conditions run in ONE
compiled program: the controllers are members of a :func:`bank` indexed by data.
"""

from __future__ import annotations

import dataclasses
import time
from pathlib import Path
from typing import Optional, Sequence

import jax
import jax.numpy as jnp

from .. import registry, results, rpo
from ..config import ConfigError, EnvConfig, EvalConfig, to_dict
from ..constants import PID_SEARCH_SEEDS
from ..control.base import Controller
from ..design import controllers as committed, pid_search
from ..design.sensor_noise import (DESIGN_NOISE, SensingPreset, design_filtered_pid,
                                   load_filtered_gains)
from ..policy import load_policy
from ..training import Variant
from . import plots, train
from .conditions import Run, evaluate_conditions, grid_rows, sensors, sr_grid


CONDITIONS = (sensors("noise x0", 0.0), sensors("noise x0.3", 0.3), sensors("noise x1", 1.0),
              sensors("noise x3", 3.0), sensors("noise x1 + latency 1 step", 1.0, 1))


# ---- RL trained for noise ---------------------------------------------------------------------
NOISE_TAG = "noise-trained"
MEMORY = 4  # observations the memory variants see (a learned filter's window)
VARIANTS = tuple(Variant(obs, tag=NOISE_TAG, history=h)  # at the RL row's cap
                 for h in (0, MEMORY) for obs in ("full", "pid"))


def policy_paths(policy_dir: Path) -> list[Path]:
    return [Path(policy_dir) / train.policy_file_name("table5", v) for v in VARIANTS]


def train_noise_rl(env_cfg: EnvConfig, train_cfg: rpo.TrainConfig, eval_cfg: EvalConfig,
                   policy_dir: Path, log=print) -> dict:
    """Every VARIANT x seed through the sensors, one program; a policy file per variant
    (evaluated by Table V's program, so no evaluation here). Returns the provenance."""
    if train_cfg.obs_noise is None or not train_cfg.randomize:
        raise ConfigError("the noise-trained RL needs train.obs_noise and train.randomize")
    t0 = time.time()
    res = train.train_runs(env_cfg, train_cfg, VARIANTS, eval_cfg, log=log)
    prov = train.run_provenance(res, VARIANTS, t0)
    train.write_policies(res, policy_paths(policy_dir), prov)
    return prov


def noise_rl_runs(policy_dir: Path, log=print) -> tuple[list["Run"], Optional[Controller]]:
    """The noise-trained variants' runs (one per seed) from their policy files, and their
    shared controller (one program trained them: the same networks); none if absent."""
    runs, ctrl = [], None
    for v, path in zip(VARIANTS, policy_paths(policy_dir)):
        if not path.is_file():
            log(f"  no {path.name}: its row needs `make sensing-gpu`")
            continue
        _, c, params, seeds, meta = load_policy(path)
        ctrl = ctrl or c
        extra = (("policy", to_dict(path.resolve())), ("noise_trained", True),
                 ("memory", v.history), ("train_noise", meta["train"]["obs_noise"]),
                 ("randomize", meta["train"]["randomize"]))
        runs += [Run(v.key, jax.tree_util.tree_map(lambda x: x[i], params), seed=s,
                     extra=extra, kind="rl_noise") for i, s in enumerate(seeds)]
    return runs, ctrl


# ---- one program for every controller ---------------------------------------------------------
def bank(members: Sequence[Controller]) -> Controller:
    """One controller that is any of ``members``: params (index, (params of each member)).
    Every member steps on the same observation and keeps its own state; the indexed one's
    action is applied (members' states may only depend on the applied action through the
    observation, as all here do). So different controllers vmap as data: one compile."""

    def init(params, obs):
        return tuple(m.init(p, obs) for m, p in zip(members, params[1]))

    def act(params, cstate, obs):
        outs = [m.act(p, s, obs) for m, p, s in zip(members, params[1], cstate)]
        a = jnp.stack([jnp.reshape(o[0], ()) for o in outs])[params[0]]
        return a, tuple(o[1] for o in outs)

    def retarget(params, cstate, shift):
        return tuple(m.retarget(p, s, shift) for m, p, s in zip(members, params[1], cstate))

    return Controller(name="bank", init=init, act=act, retarget=retarget)


def kinds_of_bank() -> list[str]:
    """The bank's members: every controller registered for Table V (registry.SENSING),
    RL's committed policy and the noise-trained RL last."""
    return [e.name for e in registry.entries(registry.SENSING) if e.name != "rl"] + ["rl", "rl_noise"]


def controllers(env_cfg: EnvConfig, files: dict, policy_path: Path, policy_dir: Path,
                log=print) -> tuple[list[Run], dict]:
    """(runs, bank members by kind): every controller registered for Table V at its caps
    (design.controllers.members: Table IV's PID at v_max 0.1 and LQR at the RL cap, the
    filtered PID and LQG at every cap they were designed for), ``files`` {name: its
    committed file}; then the committed RL (one run per seed), then the noise-trained RL
    found in ``policy_dir``."""
    loaded = committed.load(registry.SENSING, policy_path, files)
    out, members = [], {}
    for m in committed.entry_members(env_cfg, loaded, registry.SENSING):
        entry = registry.get(m.key.controller)
        extra = tuple(entry.call("row_fields", m.params).items()) if entry.row_fields else ()
        out.append(Run(m.key, m.params, extra=extra, kind=entry.name))
        members.setdefault(entry.name, m.controller)
    rl = committed.rl_member(loaded)
    rl_extra = (("policy", to_dict(Path(policy_path).resolve())),)  # Table I's MLP
    out += [Run(rl.key, jax.tree_util.tree_map(lambda x: x[i], rl.params), seed=s,
                extra=rl_extra, kind="rl") for i, s in enumerate(rl.seeds)]
    members["rl"] = rl.controller
    noise_runs, noise_ctrl = noise_rl_runs(policy_dir, log)
    if noise_ctrl is not None:
        out, members = out + noise_runs, dict(members, rl_noise=noise_ctrl)
    return out, members


def bank_params(runs: Sequence[Run], kinds: Sequence[str]):
    """(index into ``kinds``, params of every kind) per run, stacked over runs; a kind a
    run does not use holds the first run of that kind's params (valid, never applied)."""
    first = {}
    for r in runs:
        first.setdefault(r.kind, r.params)
    missing = [k for k in kinds if k not in first]
    if missing:
        raise ConfigError(f"sensing: no controller of kind(s) {missing}")
    per_run = [(jnp.int32(list(kinds).index(r.kind)),
                tuple(r.params if k == r.kind else first[k] for k in kinds)) for r in runs]
    return jax.tree_util.tree_map(lambda *x: jnp.stack([jnp.asarray(v) for v in x]), *per_run)


@dataclasses.dataclass(frozen=True)
class Outputs:
    table: Path
    figure: Optional[Path]
    gains: Path  # the filtered PID's gains (written by the design, read by the evaluation)
    policies: Path  # the noise-trained RL's policy files (written by training, or read)


def design(env_cfg: EnvConfig, eval_cfg: EvalConfig, preset: SensingPreset, preset_name: str,
           gains_path: Path, pid_gains_path: Path, log=print) -> None:
    """The filtered PID's search under noise x DESIGN_NOISE: its gains file (the winners,
    box, convergence, provenance) and the convergence figure beside it."""
    t0 = time.time()
    log(f"filtered PID search under noise x{DESIGN_NOISE:g} ({preset_name} preset)")
    found, curves, final = design_filtered_pid(env_cfg, eval_cfg, preset.search,
                                               pid_search.load_gains(pid_gains_path), log)
    prov = results.provenance({"preset": preset, "final_box": final.box, "env": env_cfg,
                               "eval": eval_cfg}, time.time() - t0,
                              seeds=list(PID_SEARCH_SEEDS))
    results.atomic_write_json(gains_path, {
        "gains": found, "objective": "SR% - FR% - 0.1*CONT_s on training initial states "
                                     f"under noise x{DESIGN_NOISE:g}",
        "design_noise": DESIGN_NOISE, "box": final.box, "include": final.include,
        "bound_margin": pid_search.BOUND_MARGIN, "convergence": curves,
        "preset": preset_name, "provenance": prov})
    plots.convergence(curves, gains_path.with_name("pid_filtered_search_convergence.png"),
                      f"Filtered PID search ({preset_name} preset, noise x{DESIGN_NOISE:g})")


def run(env_cfg: EnvConfig, eval_cfg: EvalConfig, preset: SensingPreset, preset_name: str,
        out: Outputs, policy_path: Path, pid_gains_path: Path, lqr_gains_path: Path,
        reuse_gains: bool = False, conds=CONDITIONS, log=print) -> dict:
    """Design (unless ``reuse_gains``: the gains file at out.gains), then Table V."""
    t0 = time.time()
    if reuse_gains:  # a missing or corrupt gains file fails here, before any training
        load_filtered_gains(out.gains)
    else:
        design(env_cfg, dataclasses.replace(eval_cfg, duration_s=preset.duration_s), preset,
               preset_name, out.gains, pid_gains_path, log)
    trained = {}
    if preset.train is not None:
        log(f"noise-trained RL: {len(VARIANTS)} variants x {preset.train.num_seeds} seeds")
        trained = train_noise_rl(env_cfg, preset.train, eval_cfg, out.policies, log)
    files = {"pid": pid_gains_path, "pid_filtered": out.gains, "lqr": lqr_gains_path,
             "lqg": lqr_gains_path}
    runs, members = controllers(env_cfg, files, policy_path, out.policies, log)
    kinds = [k for k in kinds_of_bank() if k in members]
    t1 = time.time()
    per_ep = evaluate_conditions(env_cfg, bank([members[k] for k in kinds]),
                                 bank_params(runs, kinds), [r.v_max for r in runs], eval_cfg,
                                 conds, runs=True)
    log(f"  {len(runs)} runs x {len(conds)} conditions x {eval_cfg.episodes} episodes "
        f"in {time.time() - t1:.1f} s")
    rows = grid_rows(runs, per_ep, conds, lambda c: {"noise": c.noise, "delay": c.delay})
    prov = results.provenance({"env": env_cfg, "eval": eval_cfg, "preset": preset,
                               "conditions": [dataclasses.asdict(c) for c in conds],
                               "policy": str(policy_path), "pid_gains": str(pid_gains_path),
                               "lqr_gains": str(lqr_gains_path), "filtered_gains": str(out.gains),
                               "policies": str(out.policies)},
                              time.time() - t0, seeds=[eval_cfg.seed])
    if trained:
        prov["noise_rl_training"] = {k: trained[k] for k in ("train_wall_s", "compile_s", "seeds")}
    doc = results.write_table(out.table, "table5", rows, eval_cfg, env_cfg.task.p_g, prov,
                              replace_all=True)
    labels, sr = sr_grid(rows)
    if out.figure is not None:
        plots.noise_sr_of_table(doc, out.figure)
    log(results.format_grid(labels, [c.name for c in conds], sr))
    return doc
