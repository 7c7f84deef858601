"""Realistic sensing (Table V) and the bumpless goal switch (docs/beyond.md): the sensing
pipeline, the filtered PID, the Kalman filter and LQG, and ``make sensing`` at smoke size."""

from __future__ import annotations

import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from pathlib import Path

from ballbeam_mjx import batch_env, observation, sensing
from ballbeam_mjx.cli import main
from ballbeam_mjx.control import lqr, pid
from ballbeam_mjx.evaluate import Disturbance, perturb
from ballbeam_mjx.design import lqr_design, pid_search

DT = 1.0 / 60.0


def _obs(k):
    """A distinct full observation per step k."""
    return jnp.arange(8, dtype=jnp.float32) * 0.01 + 0.1 * k


# ---- the pipeline ----------------------------------------------------------------------------
def test_noise_model_and_differencing():
    """Scale 0 is the true observation; otherwise noise of std NOISE_STD x scale on e, v_b,
    theta, omega, e' and e'' the differences of the noisy e, v_rz and a_prev exact."""
    o = _obs(1)
    st = sensing.init(_obs(0), jax.random.PRNGKey(0))
    seen, _ = sensing.observe(st, o, 0.0)
    np.testing.assert_array_equal(seen, o)
    run = jax.jit(jax.vmap(lambda k: sensing.observe(sensing.init(o, k), o, 2.0)[0]))
    many = np.asarray(run(jax.random.split(jax.random.PRNGKey(1), 4000)))
    z = many - np.asarray(o)
    idx = list(sensing.NOISY)
    np.testing.assert_allclose(z[:, idx].std(0), 2.0 * np.asarray(sensing.NOISE_STD), rtol=0.08)
    assert np.all(z[:, 6:] == 0)
    e_meas = many[:, 0]  # prev e's are o[0] (at rest): e' = e'' = e_meas - o[0]
    np.testing.assert_allclose(many[:, 1], e_meas - o[0], atol=1e-6)
    np.testing.assert_allclose(many[:, 2], e_meas - o[0], atol=1e-6)


def test_history_frames_newest_first_and_reset_at_episode_start():
    """Frames are the seen observations, newest first, filled with the initial observation;
    with latency frame 0 is the previous measurement; restart refills where done."""
    st = sensing.init(_obs(0), jax.random.PRNGKey(0), history=3)
    np.testing.assert_array_equal(st.frames, np.stack([_obs(0)] * 3))
    observe = jax.jit(sensing.observe)
    for k in (1, 2):
        seen, st = observe(st, _obs(k), 0.0, 0)
    np.testing.assert_array_equal(seen, np.stack([_obs(2), _obs(1), _obs(0)]))
    seen, st = observe(st, _obs(3), 0.0, 1)  # one step late: frame 0 is step 2's
    np.testing.assert_array_equal(seen, np.stack([_obs(2), _obs(2), _obs(1)]))
    # a batch of two episodes, the first one restarting
    both = jax.tree_util.tree_map(lambda x: jnp.stack([x, x]), st)
    new0 = jnp.stack([_obs(7), _obs(8)])
    fresh = jax.jit(jax.vmap(sensing.restart))(both, new0, jnp.asarray([True, False]))
    np.testing.assert_array_equal(fresh.frames[0], np.stack([_obs(7)] * 3))
    np.testing.assert_array_equal(fresh.prev_e[0], [_obs(7)[0]] * 2)
    np.testing.assert_array_equal(fresh.frames[1], st.frames)
    np.testing.assert_array_equal(fresh.key, both.key)  # the noise stream goes on
    assert sensing.observe(sensing.init(_obs(0), st.key), _obs(1), 1.0)[0].shape == (8,)


# ---- the bumpless goal switch ------------------------------------------------------------------
def test_goal_switch_is_bumpless(env, step):
    """At a goal switch e jumps by the goal change, but e' and e'' (the sensors' and the
    env's) and PID's own differences stay an order of magnitude below the jump they had
    before the history moved with the goal."""
    gains = pid.PIDGains.make(17.2, 1.58, 0.6)
    ctrl = pid.make_controller(env.cfg.task.dt)
    s = env.reset_to(jnp.float32(0.3))
    hist, sens = ctrl.init(gains, s.full_obs), sensing.init(s.full_obs, jax.random.PRNGKey(5))
    at, jump = 3, 0.2  # the goal moves 0.5 -> 0.3: e jumps by +0.2
    for k in range(at):
        obs, sens = sensing.observe(sens, s.full_obs, 1.0)
        a, hist = ctrl.act(gains, hist, obs)
        s = step(s, a)
    dist = Disturbance.make(switch_step=at, switch_to=0.5 - jump)
    s2, sens2, hist2 = perturb(env, ctrl, gains, dist, jnp.int32(at), s, sens, hist)
    assert abs(float(s2.full_obs[0] - s.full_obs[0]) - jump) < 1e-6
    obs, sens2 = sensing.observe(sens2, s2.full_obs, 1.0)
    a_new, hist2 = ctrl.act(gains, hist2, obs)
    a_old, _ = ctrl.act(gains, hist, obs)  # PID's history left on the old goal
    nxt = step(s2, jnp.clip(a_new, -env.cfg.task.a_max, env.cfg.task.a_max))
    obs_next, _ = sensing.observe(sens2, nxt.full_obs, 1.0)
    old = step(s.replace(p_g=s2.p_g), a_new)  # the env's e_{k-1}, e_{k-2} left on the old goal
    assert abs(float(old.full_obs[1])) > 0.5 * jump  # the spike the switch used to cause
    for x in (obs[1], obs[2], nxt.full_obs[1], nxt.full_obs[2], obs_next[1], obs_next[2]):
        assert abs(float(x)) < jump / 10
    assert abs(float(a_new)) < abs(float(a_old)) / 10


# ---- filtered PID ------------------------------------------------------------------------------
def _plant():
    """The identified linear model of Table III: o_k+1 = A o_k + B clip(a)."""
    m = lqr_design.load_model()
    return jnp.asarray(m.A, jnp.float32), jnp.asarray(m.B, jnp.float32)


def _closed_loop(ctrls, params, o0, v_max, steps=300, a_max=0.05):
    """Closed-loop (clipped actions, e) [controllers, steps] of each controller on the
    plant, with the env's clip of a and cap of v_rz."""
    A, B = _plant()

    def one(ctrl, p):
        def body(carry, _):
            o, c = carry
            a, c = ctrl.act(p, c, o)
            a = jnp.clip(a, -a_max, a_max)
            nxt = A @ o + B * a
            return (nxt.at[6].set(jnp.clip(nxt[6], -v_max, v_max)), c), (a, o[0])
        return jax.lax.scan(body, (o0, ctrl.init(p, o0)), None, length=steps)[1]

    out = [jax.jit(lambda p, c=c: one(c, p))(p) for c, p in zip(ctrls, params)]
    return np.stack([np.asarray(a) for a, _ in out]), np.stack([np.asarray(e) for _, e in out])


def _on_errors(ctrl, p, errors):
    """The controller's raw actions on a given error sequence (it reads e only)."""
    obs = lambda e: jnp.zeros(8, jnp.float32).at[0].set(e)
    return np.asarray(jax.lax.scan(lambda c, e: ctrl.act(p, c, obs(e))[::-1],
                                   ctrl.init(p, obs(errors[0])), jnp.asarray(errors))[1])


def test_filtered_pid_reduces_to_plain_pid():
    """A tiny filter constant gives the plain PID's actions: on the plain PID's closed-loop
    rollout of the identified plant to float32 rounding (Kp Td / dt amplifies an ulp of e
    ~600 times), and in closed loop to 0.2% of a_max. A real filter (Tf = Td / 10) cuts the D term's noise gain."""
    g = pid_search.load_gains()[0.1]
    plain, filtered = pid.make_controller(DT), pid.make_filtered_controller(DT)
    o0 = jnp.zeros(8, jnp.float32).at[0].set(-0.3)
    tiny = pid.FilteredPIDGains.make(g.kp, g.ti, g.td, 1e-9, 1e-9)
    a, e = _closed_loop([plain, filtered], [g, tiny], o0, 0.1)
    assert np.abs(e[0]).max() > 0.25 and np.abs(e[0, -50:]).max() < 0.1  # the loop does move
    np.testing.assert_allclose(a[1], a[0], rtol=0, atol=2e-3 * 0.05)
    ref = _on_errors(plain, g, e[0])
    floor = 4 * float(g.kp * g.td) / DT * np.finfo(np.float32).eps * np.abs(e[0]).max()
    np.testing.assert_allclose(_on_errors(filtered, tiny, e[0]), ref, rtol=0, atol=floor)
    noise = np.asarray(jax.random.normal(jax.random.PRNGKey(0), (400,))) * 1e-3
    filt = pid.FilteredPIDGains.make(g.kp, g.ti, g.td, float(g.td) / 10)
    assert _on_errors(filtered, filt, noise).std() < 0.3 * _on_errors(plain, g, noise).std()


# ---- Kalman filter and LQG ------------------------------------------------------------------------
def test_kalman_filter_recovers_a_linear_systems_state():
    """A double integrator driven by a random acceleration, its position measured with
    noise: the steady-state filter's estimates are far better than the measurements, and
    their errors have the covariance the filter's Riccati equation says."""
    dt, sigma, q = 0.01, 1e-3, 0.01
    A = np.array([[1.0, dt], [0.0, 1.0]])
    B = np.array([0.5 * dt**2, dt])
    C = np.array([[1.0, 0.0]])
    L, P = lqr.kalman_gain(A, C, q**2 * np.outer(B, B) + 1e-16 * np.eye(2), np.array([[sigma**2]]))
    posterior = np.sqrt(np.diag((np.eye(2) - L @ C) @ P))
    rng = np.random.default_rng(0)
    x, xh, err, raw = np.array([0.1, 0.0]), np.array([0.1, 0.0]), [], []
    for _ in range(6000):
        u = -2.0 * x[0] - 1.0 * x[1]
        x = A @ x + B * (u + q * rng.standard_normal())
        y = C @ x + sigma * rng.standard_normal(1)
        xh = lqr.kalman_update(A, B, L, C, xh, u, y)
        err.append(xh - x)
        raw.append(y[0] - x[0])
    err = np.asarray(err)[1000:]
    assert np.asarray(raw).std() > 0.9 * sigma
    assert err[:, 0].std() < 0.3 * sigma
    assert err[:, 1].std() < 0.1 * sigma * np.sqrt(2) / dt  # vs differencing the measurement
    np.testing.assert_allclose(err.std(0), posterior, rtol=0.15)


def test_lqg_without_noise_is_lqr():
    """Designed for vanishing sensor noise, LQG's estimate is the observation: its actions
    are LQR's over a closed-loop rollout of the identified model."""
    model = lqr_design.load_model()
    K = lqr_design.load_gains()[0.5]
    o0 = jnp.zeros(8, jnp.float32).at[0].set(0.2)
    a, _ = _closed_loop([lqr.make_controller(), lqr.make_lqg_controller()],
                        [jnp.asarray(K), lqr.lqg_params(model, K, 1e-7)], o0, 0.5)
    assert np.abs(a[0]).max() > 1e-3
    np.testing.assert_allclose(a[1], a[0], rtol=1e-3, atol=1e-5)
    with pytest.raises(Exception, match="positive"):
        lqr.lqg_params(model, K, 0.0)


# ---- make sensing --------------------------------------------------------------------------
@pytest.mark.heavy
def test_sensing_command_smoke(tmp_path):
    """``make sensing`` end to end at smoke size: gains, the noise-trained RL (four
    variants in one program, a policy file each), a table with a noise field per row
    (every controller x every condition), the figure."""
    assert main(["sensing", "--preset", "smoke", "--reuse-gains", "--out-dir", str(tmp_path)]) == 2
    assert not list(tmp_path.rglob("*.msgpack"))  # no gains file: refused before any training
    assert main(["sensing", "--preset", "smoke", "--out-dir", str(tmp_path)]) == 0
    gains = json.loads((tmp_path / "pid_filtered_gains.json").read_text())
    assert set(gains["gains"]) == {"0.1", "0.3", "0.5"}
    assert all({"kp", "ti", "td", "tf", "te"} <= set(g) for g in gains["gains"].values())
    t5 = json.loads((tmp_path / "table5.json").read_text())
    assert t5["table"] == "table5"
    rows = t5["rows"]
    labels = list(dict.fromkeys(r["controller_label"] for r in rows))
    assert labels[:2] == ["PID, v_max 0.1", "PID filtered, v_max 0.1"]
    assert {r["controller"] for r in rows} == {"pid", "pid_filtered", "lqr", "lqg", "rl"}
    trained = [r for r in rows if r.get("noise_trained")]
    assert {(r["obs"], r["memory"]) for r in trained} == {("full", 0), ("pid", 0), ("full", 4),
                                                          ("pid", 4)}
    assert all(r["train_noise"] == [0.0, 3.0] and len(r["randomize"]) == 3 for r in trained)
    assert {Path(r["policy"]).name for r in trained} == {p.name for p in (tmp_path / "policies").glob("*.msgpack")}
    from ballbeam_mjx.policy import load_policy
    params = load_policy(tmp_path / "policies" / "table5_mlp_pid_vmax0.5_memory4.msgpack")[2]
    np.testing.assert_array_equal(params[2][0], batch_env.actor_mask(jnp.asarray(observation.PID.mask()), 4))
    assert len(rows) == len(labels) * 5
    assert {(r["noise"], r["delay"]) for r in rows} == {(0.0, 0), (0.3, 0), (1.0, 0), (3.0, 0),
                                                        (1.0, 1)}
    assert all(r["name"] == f"{r['controller_label']} | {r['condition']}" for r in rows)
    rl = [r for r in rows if r["controller"] == "rl"]
    assert rl and all(len(r["seeds"]) == len(r["SR"]["per_seed"]) for r in rl)
    assert all(len(r["seeds"]) > 1 for r in rl if not r.get("noise_trained"))  # the committed 5
    assert all(r["actor"] == "mlp" and r["policy"].endswith("rl_full.msgpack")
               for r in rl if not r.get("noise_trained"))
    assert all("gains" in r for r in rows if r["controller"].startswith("pid"))
    # Every row carries its interval over the episodes (a one-run row's ci95: not its point).
    assert all(len(r["SR"]["per_seed_ci95"]) == len(r["seeds"]) for r in rows)
    assert all(r["SR"]["ci95"][0] < r["SR"]["ci95"][1] for r in rows if len(r["seeds"]) == 1)
    assert (tmp_path / "noise_sr.png").stat().st_size > 5_000
    for key in ("command", "git_commit", "device", "wall_s", "config"):
        assert key in t5["provenance"]
