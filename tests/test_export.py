"""Deployment export: the ONNX graph (run by ONNX Runtime) and the numpy reference on the
.npz give the JAX policy's actions, normaliser and observation mask included."""

from __future__ import annotations

import argparse

import jax
import jax.numpy as jnp
import numpy as np
import onnx
import pytest

from ballbeam_mjx import export
from ballbeam_mjx.policy import load_policy
from ballbeam_mjx.config import ConfigError

TOL = 1e-6  # the bound on |action - JAX action|, float32


@pytest.fixture(scope="module")
def policy():
    """(env, controller, seed-0 params) of the committed policy file."""
    env, ctrl, params, seeds, _ = load_policy(export.default_policy_path())
    return env, ctrl, jax.tree_util.tree_map(lambda x: x[0], params)


@pytest.fixture(scope="module")
def written(tmp_path_factory):
    """The files the `export` command writes (through its own parser), for seed index 0."""
    out = tmp_path_factory.mktemp("export")
    parser = argparse.ArgumentParser()
    export.add_parser(parser.add_subparsers(), lambda p: p.add_argument("--set", default=[]))
    args = parser.parse_args(["export", "--out-dir", str(out)])
    args.func(args, None)
    (npz,) = out.glob("*.npz")
    (onnx_path,) = out.glob("*.onnx")
    return dict(np.load(npz, allow_pickle=False)), onnx_path


def real_states(env, ctrl, params) -> np.ndarray:
    """Full observations along the policy's own closed-loop rollouts (4 starts x 60 steps)."""
    def run(p_b):
        def body(state, _):
            nxt = env.step(state, ctrl.act(params, ctrl.init(params, state.full_obs), state.full_obs)[0])
            return nxt, nxt.full_obs
        return jax.lax.scan(body, env.reset_to(p_b), None, length=60)[1]
    starts = jnp.asarray([0.08, 0.3, 0.7, 0.92], jnp.float32)
    return np.asarray(jax.jit(jax.vmap(run))(starts)).reshape(-1, 8)


@pytest.fixture(scope="module")
def observations(policy, written):
    """1000 observations: 240 visited states plus 760 spread 3 training stds wide."""
    obs = np.concatenate([real_states(*policy), export.check_observations(written[0], 760, 1)])
    assert obs.shape == (1000, 8) and obs.dtype == np.float32
    return obs


def test_onnx_and_numpy_equal_jax(policy, written, observations):
    env, ctrl, params = policy
    p, onnx_path = written
    ref = np.asarray(export.jax_policy(ctrl, params)(observations))
    assert np.abs(ref).max() > 0.5 * env.cfg.task.a_max  # actions reach well into the range
    assert np.std(ref) > 0.1 * env.cfg.task.a_max  # and are not saturated at one value
    model = onnx.load(onnx_path)
    onnx.checker.check_model(model, full_check=True)
    got_onnx = export.onnx_policy(model.SerializeToString())(observations)
    got_np = export.numpy_policy(p, observations)
    assert got_onnx.shape == got_np.shape == (1000, 1)
    np.testing.assert_allclose(got_onnx[:, 0], ref, rtol=0, atol=TOL)
    np.testing.assert_allclose(got_np[:, 0], ref, rtol=0, atol=TOL)
    # one observation, no batch axis
    np.testing.assert_allclose(export.numpy_policy(p, observations[7]), ref[7:8], rtol=0, atol=TOL)


def test_mask_goes_with_the_export(policy, observations):
    """A policy trained on a masked subset: the exported files zero the same inputs."""
    env, ctrl, params = policy
    mask = jnp.asarray([1, 1, 1, 0, 1, 1, 0, 1], jnp.float32)
    masked = (params[0], params[1], mask)
    p = export.policy_arrays(env, masked)
    ref = np.asarray(export.jax_policy(ctrl, masked)(observations))
    assert np.abs(ref - np.asarray(export.jax_policy(ctrl, params)(observations))).max() > 1e-3
    got_onnx = export.onnx_policy(export.onnx_model(p).SerializeToString())(observations)
    np.testing.assert_allclose(got_onnx[:, 0], ref, rtol=0, atol=TOL)
    np.testing.assert_allclose(export.numpy_policy(p, observations)[:, 0], ref, rtol=0, atol=TOL)


def test_subset_indices_select_the_same_inputs(written, observations):
    """An actor on 4 of the 8 inputs (obs_indices): ONNX's Gather and numpy's indexing agree,
    and the inputs left out do not move the action."""
    full, _ = written
    idx = np.asarray([0, 1, 2, 6])
    p = {**full, "obs_indices": idx, "obs_mean": full["obs_mean"][idx],
         "obs_std": full["obs_std"][idx], "kernel_0": full["kernel_0"][idx]}
    got_onnx = export.onnx_policy(export.onnx_model(p).SerializeToString())(observations)
    np.testing.assert_allclose(got_onnx, export.numpy_policy(p, observations), rtol=0, atol=TOL)
    moved = observations.copy()
    moved[:, [3, 4, 5, 7]] += 1.0
    np.testing.assert_array_equal(export.numpy_policy(p, moved),
                                  export.numpy_policy(p, observations))


def test_bad_input_is_one_line(tmp_path):
    with pytest.raises(ConfigError) as err:
        export.export(tmp_path / "missing.msgpack", 0, tmp_path)
    assert "missing.msgpack" in str(err.value) and "\n" not in str(err.value)
    with pytest.raises(ConfigError) as err:
        export.export(export.default_policy_path(), 99, tmp_path)
    assert "--seed-index" in str(err.value) and "\n" not in str(err.value)
    assert not list(tmp_path.iterdir())  # nothing written


# ---- every kind of committed policy ---------------------------------------------------------
# One file of each kind under experiments/results/policies/, with the head its flag picks.
KINDS = {
    "rl_full": "mlp",                          # Table I, full observation
    "table1_brax_ppo_full": "mlp",             # stock Brax PPO
    "table2_mlp_pid_vmax0.3": "mlp",           # Table II: a file with actor heads, MLP flag
    "table2_linear_pid_vmax0.3": "linear",     # Table II: the linear head
    "table3_mlp_pid-vz_vmax0.5": "mlp",        # Table III: an observation subset (a mask)
    "table2_pid_pid_vmax0.3_from-the-searched-gains": "pid",  # Table II: RL-PID's head
    "table5_mlp_full_vmax0.5": "mlp",          # Table V: noise-trained through the filter
    "table5_mlp_pid_vmax0.5_memory4": "mlp",   # Table V: the filter and memory (4 frames)
}


def _compare(p, onnx_bytes, ctrl, params, obs):
    """max |action - JAX action| of the .npz (numpy) and the ONNX graph (ONNX Runtime)."""
    ref = np.asarray(export.jax_policy(ctrl, params)(obs))
    got_np = export.numpy_policy(p, obs)[:, 0]
    got_onnx = export.onnx_policy(onnx_bytes)(obs)[:, 0]
    return ref, np.abs(got_np - ref).max(), np.abs(got_onnx - ref).max()


@pytest.mark.parametrize("name", sorted(KINDS))
def test_every_kind_of_committed_policy_exports(name, tmp_path, capsys):
    """Through the command (cli.main): exit 0, and both files give the JAX policy's actions
    at 1e-6 on observations the test draws itself (not the command's own check)."""
    from ballbeam_mjx.cli import main
    path = export.results.POLICY_DIR / f"{name}.msgpack"
    assert main(["export", "--policy", str(path), "--out-dir", str(tmp_path)]) == 0
    assert f"{KINDS[name]} actor" in capsys.readouterr().out
    (npz,), (onnx_path,) = tmp_path.glob("*.npz"), tmp_path.glob("*.onnx")
    assert npz.name == f"{name}_seed0.npz"  # the cap's dot kept in the name
    p = dict(np.load(npz, allow_pickle=False))
    assert str(p["head"]) == KINDS[name]
    assert p["obs_mask"].ndim == (2 if "memory" in name else 1)  # a one-frame stack: one observation
    env, ctrl, params, _, meta = load_policy(path, filtered=False)  # the files' inputs
    assert ("obs_filter" in p) == (meta["train"].get("obs_filter") is not None)
    one = jax.tree_util.tree_map(lambda x: x[0], params)
    obs = export.check_observations(p, 300, seed=11)
    ref, d_np, d_onnx = _compare(p, onnx_path.read_bytes(), ctrl, one, obs)
    assert np.std(ref) > 0.05 * env.cfg.task.a_max  # actions that vary: a real comparison
    assert d_np <= TOL and d_onnx <= TOL, (d_np, d_onnx)


def test_a_filtered_policy_deploys_as_the_filter_then_the_files(tmp_path):
    """A policy trained through the PID filter: the filter (sensing.filtered_obs with the
    files' obs_filter Tf, Te, dt) run over an episode's observations, then the .npz, gives
    the actions of the controller the evaluation runs (the filter inside it) at 1e-6."""
    from ballbeam_mjx import sensing
    name = "table5_mlp_full_vmax0.5"
    out = export.export(export.results.POLICY_DIR / f"{name}.msgpack", 0, tmp_path)
    p = dict(np.load(out["paths"]["npz"], allow_pickle=False))
    tf, te, dt = (float(x) for x in p["obs_filter"])
    env, ctrl, params, _, _ = load_policy(export.results.POLICY_DIR / f"{name}.msgpack")
    one = jax.tree_util.tree_map(lambda x: x[0], params)
    rng = np.random.default_rng(5)
    obs = export.check_observations(p, 40, seed=3)  # 40 steps of one episode-like stream
    obs[:, 0] = np.cumsum(rng.normal(0.0, 1e-3, 40)) + 0.2  # e moves smoothly
    state, filt = ctrl.init(one, obs[0]), sensing.filter_init(obs[0][0])
    for o in obs:
        a, state = ctrl.act(one, state, o)
        seen, filt = sensing.filtered_obs(filt, jnp.asarray(o), tf, te, dt)
        assert abs(float(export.numpy_policy(p, np.asarray(seen))[0]) - float(a)) <= TOL


def test_the_rl_pid_head_exports_its_law():
    """An RL-PID run built here on a Table II file's env and normaliser (the pid flag on,
    gains 8, 1 s, 0.5 s): its export is the PID law of those gains over a_max through tanh
    (rpo.with_actor_heads), as JAX's."""
    from ballbeam_mjx import rpo
    env, _, stacked, _, meta = load_policy(export.results.POLICY_DIR / "table2_linear_pid_vmax0.3.msgpack")
    normalizer, _, mask = jax.tree_util.tree_map(lambda x: x[0], stacked)
    cfg = rpo.TrainConfig(actors=("mlp", "linear", "pid"), hidden=(8,))
    nets = rpo.make_networks(env, cfg)
    pol = nets.policy_network.init(jax.random.PRNGKey(3))
    gains = jnp.asarray([8.0, 1.0, 0.5])
    pol = dict(pol, use_pid=jnp.float32(1.0),
               pid=dict(pol["pid"], log_gains=jnp.log(gains) / rpo.PID_LOG_SCALE))
    params = (normalizer, pol, mask)
    p = export.policy_arrays(env, params)
    dt, a_max = env.cfg.task.dt, env.cfg.task.a_max
    assert str(p["head"]) == "pid"
    np.testing.assert_allclose(p["kernel_0"][:3, 0] * a_max, [8.0 * dt, 8.0, 8.0 * 0.5 / dt], rtol=1e-5)
    obs = export.check_observations(p, 300, seed=5)
    ctrl = rpo.make_policy_controller(env, nets)
    ref, d_np, d_onnx = _compare(p, export.onnx_model(p).SerializeToString(), ctrl, params, obs)
    assert np.std(ref) > 0.05 * a_max
    assert d_np <= TOL and d_onnx <= TOL, (d_np, d_onnx)
