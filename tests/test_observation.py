"""The observation spec (ballbeam_mjx/observation.py): the env's vector has its size and
order, the subsets select by name, and no other module of the package writes the vector's
size or a field's position as a number."""

from __future__ import annotations

import re
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from ballbeam_mjx import observation
from ballbeam_mjx.observation import IDX, SIZE

PACKAGE = Path(__file__).resolve().parent.parent / "ballbeam_mjx"

# How a module would write the observation's size or a field's position as a number (every
# form the code had before the spec: sizes of arrays, shapes in docstrings, positional reads).
SIZE_LITERALS = (
    r"\b(ones|zeros|full|eye|empty)\(\s*\(?\s*8\b",  # np.zeros(8), np.eye(8), zeros((8, 4))
    r"(ones|zeros|full|empty|broadcast_to|reshape|normal|uniform|Array)\([^()]*\([^()]*,\s*8\s*\)",
    r",\s*8\)\s*,\s*(np|jnp)\.\w*float",  # np.ones((len(seeds), 8), np.float32)
    r"\(\s*8\s*,\s*\)", r"\(\s*8\s*,\s*8\s*\)",  # (8,) (8, 8)
    r"\[\s*:?\s*8\s*[,\]]",  # theta[:8, r], theta[8, r]
    r"\b\w*(obs|OBS)\w*\s*=\s*8\b",  # full_obs_size = 8, OBS_SIZE = 8, obs_dim=8
    r"shape\[-?\d\]\s*==\s*8\b",
    r"\[\s*[A-Za-z]\w*(,\s*\w+)*,\s*8\s*\]",  # [N, 8], [P, E, 8] in docstrings
    r"\bfull 8\b", r"\b8-(vector|dim)",  # "the full 8", "8-vector"
    r"\bfull_obs\w*\[\s*(\.\.\.\s*,\s*|:\s*,\s*)?\d+\s*\]",  # full_obs[4], full_obs[..., 0]
    r"(^|[^\w.])obs\[\s*\d+\s*\]",  # obs[0]
)
FORMER = ("m = np.zeros(8, np.float32)", "A, B = np.zeros((8, 8)), np.zeros(8)",
          "state['2'] = np.ones((len(seeds), 8), np.float32)", "self.full_obs_size = 8",
          "OBS_SIZE = 8", "A[i], B[i] = theta[:8, r], theta[8, r]", "K: jnp.ndarray  # (8,) gain",
          "mask = jnp.ones((cfg.num_seeds, 8), jnp.float32)", "obs [N, 8] float32",
          "full_obs: jnp.ndarray  # [P, E, 8]", "x = kalman_update(A, B, L, C, x, full_obs[7], y)",
          "e = jnp.abs(new.full_obs[..., 0])", "new = filter_update(st, obs[0], tf, te, dt)",
          "rng.standard_normal((n, 8))", "critic='privileged (full 8)'", "the FULL 8-vector")


def _literals(text: str) -> list[tuple[int, str]]:
    return [(i, line.strip()) for i, line in enumerate(text.splitlines(), 1)
            if any(re.search(p, line) for p in SIZE_LITERALS)]


def test_the_scan_catches_every_former_form():
    assert all(_literals(line) for line in FORMER), [l for l in FORMER if not _literals(l)]
    assert not _literals("CONTROLLER = functools.lru_cache(maxsize=8)(pid.make_controller)")
    assert not _literals("rungs=((2048, 8), (512, 32))")


def test_no_observation_size_literal_outside_the_spec():
    found = [f"{p.relative_to(PACKAGE.parent)}:{i}: {line}"
             for p in sorted(PACKAGE.rglob("*.py")) if p.name != "observation.py"
             for i, line in _literals(p.read_text())]
    assert not found, "\n".join(found)


def test_the_env_builds_the_spec_vector(env):
    s = env.reset_to(jnp.float32(0.3))
    assert s.full_obs.shape == (SIZE,) == (len(observation.NAMES),)
    s = env.step(s, jnp.float32(0.02))
    f = observation.fields(s.full_obs)
    assert float(f.v_rz) == pytest.approx(float(s.v_cmd)) and float(f.a_prev) == pytest.approx(0.02)
    assert float(f.e) == pytest.approx(float(s.data.qpos[env.idx.ball_qpos] - s.p_g))
    assert float(f.theta) == pytest.approx(float(s.data.qpos[env.idx.beam_qpos]))
    np.testing.assert_array_equal(observation.vector(f), s.full_obs)
    assert [getattr(IDX, n) for n in observation.NAMES] == list(range(SIZE))


def test_subsets_name_their_fields():
    assert observation.PID.fields == ("e", "de", "dde")
    assert observation.FULL.indices == tuple(range(SIZE))
    assert observation.subset("pid+vz+beam").indices == (0, 1, 2, 6, 4, 5)  # the trained order
    for s in observation.SUBSETS.values():  # RL-PID's head reads e, e', e'' first
        assert s.fields[:observation.PID.size] == observation.PID.fields
        np.testing.assert_array_equal(np.flatnonzero(s.mask()), sorted(s.indices))
    assert observation.ABLATION_ORDER[0] == "pid" and observation.ABLATION_ORDER[-1] == "full"
    with pytest.raises(KeyError, match="unknown actor observation"):
        observation.subset("rgb")


def test_layout_and_the_one_selection():
    assert observation.layout(["pid", "pid"]) is observation.PID
    assert observation.layout(["pid", "full"]) is observation.FULL
    o = jnp.arange(SIZE, dtype=jnp.float32) + 1.0
    pid = observation.PID
    # a run on PID's inputs in its own program and in a program of several subsets
    np.testing.assert_array_equal(observation.actor_input(o, pid.mask(), pid.indices), o[:3])
    full = observation.actor_input(o, pid.mask(), observation.FULL.indices)
    np.testing.assert_array_equal(full, o * pid.mask())
    frames = jnp.stack([o, 2 * o])
    stacked = observation.actor_input(frames, jnp.stack([pid.mask()] * 2), pid.indices)
    np.testing.assert_array_equal(stacked, jnp.concatenate([o[:3], 2 * o[:3]]))
    assert jax.jit(lambda x: observation.actor_input(x, pid.mask(), pid.indices))(o).shape == (3,)


def test_a_stored_config_with_an_unknown_field_is_a_clear_error():
    """Every committed sidecar loads; one holding a field no config has (a file of another
    version, e.g. task.obs_mode before it was task.obs) is a one-line error, not a run on
    that field's default."""
    import json
    from ballbeam_mjx import config, policy
    from ballbeam_mjx.config import ConfigError
    from ballbeam_mjx.results import POLICY_DIR
    sides = sorted(POLICY_DIR.glob("*.json"))
    assert sides and all(policy.env_cfg_from_dict(json.loads(p.read_text())["env"]) for p in sides)
    env = json.loads(sides[0].read_text())["env"]
    old = dict(env, task=dict({k: v for k, v in env["task"].items() if k != "obs"}, obs_mode="pid"))
    with pytest.raises(ConfigError, match="obs_mode is not field"):
        policy.env_cfg_from_dict(old)
    with pytest.raises(ConfigError):
        config.apply_overrides(config.EnvConfig(), ["task.obs_mode=pid"])
