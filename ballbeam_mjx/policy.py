"""Policy files: every seed's actor parameters (stacked) as msgpack, a JSON sidecar with
the env and training config, and loading them back as a Controller for the evaluation.

A file holds everything needed to rebuild the policy: the sidecar's config rebuilds the
env and the networks, the msgpack the normaliser, actor weights and observation mask.
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import flax.serialization
import jax
import jax.numpy as jnp
import numpy as np

from . import observation, results, rpo
from .config import (ConfigError, EnvConfig, GeometricConfig, PhysicsConfig, RewardConfig,
                     TaskConfig, shown, to_dict)
from .env import BallBeamEnv


def export_policy(path: Path, env_cfg: EnvConfig, train_cfg: rpo.TrainConfig, params,
                  seeds: list[int], prov: dict) -> None:
    """Policy parameters of every seed (stacked) as msgpack, plus a JSON sidecar."""
    path = Path(path)
    state = flax.serialization.to_state_dict(jax.device_get(params))
    results.atomic_write_bytes(path, flax.serialization.msgpack_serialize(state))
    results.atomic_write_json(path.with_suffix(".json"), {
        "env": to_dict(env_cfg), "train": to_dict(train_cfg), "seeds": seeds,
        "provenance": prov})


def _build(cls, values: dict):
    """A config dataclass from its JSON dict (lists back to tuples). A key that is no field
    of ``cls`` (a file of another version) is an error: left out, its field would silently
    take the default."""
    unknown = sorted(set(values) - {f.name for f in dataclasses.fields(cls)})
    if unknown:
        raise ConfigError(f"policy sidecar: {', '.join(unknown)} {'is' if len(unknown) == 1 else 'are'} "
                          f"not field(s) of {cls.__name__} (a file written by another version)")
    kw = {}
    for f in dataclasses.fields(cls):
        if f.name in values:
            v = values[f.name]
            kw[f.name] = tuple(tuple(x) if isinstance(x, list) else x for x in v) \
                if isinstance(v, list) else v
    return cls(**kw)


def env_cfg_from_dict(d: dict) -> EnvConfig:
    """The EnvConfig of a sidecar; the MJCF is this checkout's (the path is not kept)."""
    physics = _build(PhysicsConfig, {k: v for k, v in d["physics"].items() if k != "mjcf_path"})
    return EnvConfig(physics=physics, geometric=_build(GeometricConfig, d["geometric"]),
                     task=_build(TaskConfig, d["task"]),
                     reward=_build(RewardConfig, d["reward"]))


def _params_template(env: BallBeamEnv, train_cfg: rpo.TrainConfig, n_seeds: int):
    """The networks and the structure of the stacked params (shapes only: jax.eval_shape
    traces the smallest trainer's start without running it, so loading a file costs no
    environment resets; the msgpack supplies every value)."""
    t = rpo.make_trainer(env, dataclasses.replace(train_cfg, num_envs=train_cfg.num_minibatches,
                                                  randomize=()))
    template = jax.eval_shape(jax.vmap(lambda k: rpo.policy_params(t.init(k))),
                              jax.random.split(jax.random.PRNGKey(0), n_seeds))
    return t.nets, template


def _tuples(v):
    """JSON lists back to the config's (nested) tuples."""
    return tuple(_tuples(x) for x in v) if isinstance(v, list) else v


def load_policy(path: Path, filtered: bool = True):
    """(env, policy controller, stacked params, seeds, sidecar) from an exported policy.
    ``filtered=False``: a policy trained through the PID filter (TrainConfig.obs_filter)
    gets a controller that reads its inputs as given, the filter's output (the export's
    files, whose deployment runs the filter)."""
    path = Path(path)
    side = path.with_suffix(".json")
    if not path.is_file() or not side.is_file():
        raise ConfigError(f"no policy at {shown(path)} (needs {path.name} and {side.name}): run `make train`")
    try:
        meta = json.loads(side.read_text())
        env = BallBeamEnv(env_cfg_from_dict(meta["env"]))
        train_cfg = rpo.TrainConfig(**{k: _tuples(v) for k, v in meta["train"].items()
                                       if k != "curriculum"})
        seeds = meta["seeds"]
        nets, template = _params_template(env, train_cfg, len(seeds))
        state = flax.serialization.msgpack_restore(path.read_bytes())
        if "2" not in state:  # files written before observation masks: the full mask
            state["2"] = np.ones((len(seeds), observation.SIZE), np.float32)
        params = flax.serialization.from_state_dict(template, state)
        params = jax.tree_util.tree_map(jnp.asarray, params)
    except ConfigError:
        raise
    except Exception as err:
        msg = str(err).splitlines()[0] if str(err) else type(err).__name__
        raise ConfigError(f"corrupt policy file {shown(path)}: {msg}") from err
    obs_filter = train_cfg.obs_filter if filtered else None
    return env, rpo.make_policy_controller(env, nets, obs_filter), params, seeds, meta
