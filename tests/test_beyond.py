"""Beyond the paper (docs/beyond.md): observation masks, disturbances, the LQR design, the
robustness suite's model swaps and CLI, the observation-subset runner and the report's
computed sentences for Tables III and IV."""

from __future__ import annotations

import dataclasses
import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from mujoco import mjx

from ballbeam_mjx import observation, training
from ballbeam_mjx.experiments import ablation, conditions, findings, presets, report, robustness
from ballbeam_mjx.cli import main
from ballbeam_mjx.config import EnvConfig, EvalConfig, to_dict
from ballbeam_mjx.control import lqr, pid
from ballbeam_mjx.evaluate import Disturbance, rollout


# ---- observation subsets as masks -------------------------------------------------------
@pytest.mark.parametrize("mode", sorted(observation.SUBSETS))
def test_obs_mask_zeroes_the_absent_signals(env, mode):
    s = env.reset_to(jnp.float32(0.3), obs_mask=observation.subset(mode).mask())
    assert s.obs.shape == (observation.SIZE,)
    keep = np.zeros(observation.SIZE, bool)
    keep[list(observation.subset(mode).indices)] = True
    np.testing.assert_allclose(np.asarray(s.obs)[keep], np.asarray(s.full_obs)[keep])
    assert not np.any(np.asarray(s.obs)[~keep])


def test_obs_subsets_share_one_program():
    groups = training.groups(ablation.OBS_SUBSETS)
    assert len(groups) == 1 and training.env_config(EnvConfig(), groups[0]).task.obs == "full"
    assert [c.obs for c in groups[0]] == ["pid", "pid+vz", "pid+vz+beam", "pid+vz+beam+vb", "full"]


def test_reference_row_only_for_an_identical_run(tmp_path, monkeypatch):
    """The full-8 subset is Table I's run when every training setting matches and the row
    was made by this very code (its commit, clean)."""
    from ballbeam_mjx import results
    from ballbeam_mjx.experiments import recheck
    cond = ablation.OBS_SUBSETS[-1]
    env_cfg, train_cfg, ev = EnvConfig(), presets.TRAIN["gpu"], EvalConfig()
    rl_env = dataclasses.replace(env_cfg, task=dataclasses.replace(
        env_cfg.task, v_max=0.5, obs="full", init_outside_goal=False))
    cfg = to_dict({"env": rl_env, "train": train_cfg, "eval": ev, "caps": [0.5]})
    stat = {"mean": 1.0, "per_seed": [1.0] * 5}
    row = {"name": cond.name, "controller": "rl", "obs": "full", "v_max": 0.5, "actor": "mlp",
           "seeds": [0, 1, 2, 3, 4], **{k: stat for k in results.METRIC_KEYS},
           "provenance": {"config": cfg, "git_commit": "c0ffee"}}
    path = tmp_path / "table1.json"
    path.write_text(json.dumps({"rows": [row]}))
    monkeypatch.setattr(results, "git_commit", lambda: "c0ffee")
    assert ablation.reference_row(cond, path, env_cfg, train_cfg, ev)["name"] == cond.name
    for other in ("c0ffee+dirty", "beef"):  # another commit, or a tree that differs from it
        monkeypatch.setattr(results, "git_commit", lambda: other)
        assert ablation.reference_row(cond, path, env_cfg, train_cfg, ev) is None
    monkeypatch.setattr(results, "git_commit", lambda: "c0ffee")
    # A copy is checked against its source later: stale once the source row changed.
    copy = dict(row, source="table1.json (identical config)")
    assert recheck.stale_copy(copy, tmp_path) is None
    path.write_text(json.dumps({"rows": [dict(row, SR={"mean": 1.0, "per_seed": [1.0, 1, 1, 1, 0.5]})]}))
    assert "per-seed SR differ" in recheck.stale_copy(copy, tmp_path)
    other = dataclasses.replace(train_cfg, learning_rate=1e-3)
    assert ablation.reference_row(cond, path, env_cfg, other, ev) is None
    assert ablation.reference_row(ablation.OBS_SUBSETS[0], path, env_cfg, train_cfg, ev) is None
    assert ablation.reference_row(cond, tmp_path / "missing.json", env_cfg, train_cfg, ev) is None


# ---- disturbances --------------------------------------------------------------------------
def test_disturbances(env):
    """No disturbance == the nominal rollout; a goal switch moves e by the goal change; an
    impulse moves the ball's velocity by dv; latency and noise change the episode."""
    gains = pid.PIDGains.make(17.0, 1.6, 0.6)
    ctrl = pid.make_controller(env.cfg.task.dt)
    s0 = env.reset_to(jnp.float32(0.3))
    n, at = 24, 10
    nominal = jax.jit(lambda: rollout(env, ctrl, gains, s0, n, True))()[1]
    dists = [Disturbance.make(), Disturbance.make(switch_step=at, switch_to=0.3),
             Disturbance.make(impulse_step=at, impulse_dv=0.2), Disturbance.make(delay=1),
             Disturbance.make(noise_scale=1.0)]
    stacked = jax.tree_util.tree_map(lambda *a: jnp.stack(a), *dists)
    run = jax.jit(jax.vmap(lambda d: rollout(env, ctrl, gains, s0, n, True, EvalConfig(), d,
                                             jax.random.PRNGKey(3))[1]))
    tr = jax.tree_util.tree_map(np.asarray, run(stacked))
    for k in nominal:
        np.testing.assert_allclose(tr[k][0], nominal[k], rtol=1e-3, atol=1e-4)  # float order
    # before the event nothing differs; right after it the jump is the disturbance
    np.testing.assert_allclose(tr["e"][1][:at + 1], tr["e"][0][:at + 1], atol=1e-7)
    assert abs(tr["e"][1][at + 1] - tr["e"][0][at + 1] - 0.2) < 5e-3
    np.testing.assert_allclose(tr["v_b"][2][:at + 1], tr["v_b"][0][:at + 1], atol=1e-7)
    assert abs(tr["v_b"][2][at + 1] - tr["v_b"][0][at + 1] - 0.2) < 0.02
    for i in (3, 4):
        assert np.abs(tr["a"][i] - tr["a"][0]).max() > 1e-6


# ---- LQR -----------------------------------------------------------------------------------
def _true_model(rng):
    A, B = np.zeros((8, 8)), np.zeros(8)
    dyn = np.zeros((9, 4))
    dyn[[0, 3, 4, 5], [0, 1, 2, 3]] = 0.9
    dyn += 0.05 * rng.standard_normal((9, 4))
    for r, i in enumerate(lqr.DYNAMIC_ROWS):
        A[i], B[i] = dyn[:8, r], dyn[8, r]
    A[1], B[1] = A[0] - np.eye(8)[0], B[0]
    A[2], B[2] = A[0] - np.eye(8)[0] - np.eye(8)[1], B[0]
    A[6, 6], B[6], B[7] = 1.0, 1.0, 1.0
    return A, B


def test_lqr_fit_recovers_a_linear_system_and_stabilises_it():
    rng = np.random.default_rng(0)
    A, B = _true_model(rng)
    E, T = 8, 120
    o = np.zeros((E, T + 1, 8))
    a = np.zeros((E, T + 1))
    o[:, 0] = 0.01 * rng.standard_normal((E, 8))
    for k in range(T):
        a[:, k + 1] = 0.01 * rng.uniform(-1, 1, E)
        o[:, k + 1] = o[:, k] @ A.T + np.outer(a[:, k + 1], B)
    model = lqr.fit(o, a, np.ones((E, T + 1), bool), ridge=0.0)
    np.testing.assert_allclose(model.A, A, atol=1e-6)
    np.testing.assert_allclose(model.B, B, atol=1e-6)
    assert model.residual_std.max() < 1e-8
    K = lqr.dlqr(model, *lqr.weights(1.0))
    assert lqr.closed_loop_radius(model, K) < 1.0
    ctrl = lqr.make_controller()
    o0 = jnp.asarray(o[0, 5], jnp.float32)
    act, _ = ctrl.act(jnp.asarray(K, jnp.float32), ctrl.init(K, o0), o0)
    np.testing.assert_allclose(float(act), -float(np.dot(K, o[0, 5])), rtol=1e-4)


# ---- robustness ------------------------------------------------------------------------------
def test_physics_conditions_touch_only_the_listed_model_fields():
    base = conditions.condition_env(EnvConfig(), conditions.Condition("nominal")).model
    seen = set()
    for c in robustness.CONDITIONS:
        if not c.physics:
            continue
        m = conditions.condition_env(EnvConfig(), c).model
        changed = {f.name for f in dataclasses.fields(mjx.Model)
                   if isinstance(getattr(base, f.name, None), (np.ndarray, jax.Array))
                   and (np.shape(getattr(base, f.name)) != np.shape(getattr(m, f.name))
                        or not np.array_equal(np.asarray(getattr(base, f.name)),
                                              np.asarray(getattr(m, f.name))))}
        assert changed, c.name
        assert changed <= set(conditions.MODEL_FIELDS), (c.name, changed)
        seen |= changed
    assert seen == set(conditions.MODEL_FIELDS)


@pytest.mark.heavy
def test_lqr_and_robustness_cli_smoke(tmp_path):
    """``make lqr`` and ``make robustness`` end to end at smoke size."""
    out = tmp_path / "lqr"
    assert main(["lqr", "--preset", "smoke", "--episodes", "4", "--out-dir", str(out)]) == 0
    gains = json.loads((out / "lqr_gains.json").read_text())
    assert set(gains["gains"]) == {"0.1", "0.3", "0.5"}
    t3 = json.loads((out / "table3.json").read_text())
    assert {r["name"] for r in t3["rows"]} == {f"LQR (full obs), v_max {c:g}" for c in (0.1, 0.3, 0.5)}
    rob = tmp_path / "rob"
    conds = "nominal,ball mass +30%,latency 1 step"
    assert main(["robustness", "--preset", "smoke", "--conditions", conds,
                 "--lqr-gains", str(out / "lqr_gains.json"), "--out-dir", str(rob)]) == 0
    t4 = json.loads((rob / "table4.json").read_text())
    labels = {r["controller_label"] for r in t4["rows"]}
    assert len(labels) == 3 and len(t4["rows"]) == 9
    assert {r["condition"] for r in t4["rows"]} == set(conds.split(","))
    # Every row carries its interval over the episodes: a one-run row's ci95 is not its point.
    for r in t4["rows"]:
        assert len(r["SR"]["per_seed_ci95"]) == len(r["seeds"])
        if len(r["seeds"]) == 1:
            assert r["SR"]["ci95"] == r["SR"]["per_seed_ci95"][0]
            assert r["SR"]["ci95"][0] < r["SR"]["ci95"][1]  # Wilson's at 4 episodes is wide
    assert (rob / "robustness_sr.png").stat().st_size > 5_000
    for key in ("command", "git_commit", "device", "jax", "mujoco", "wall_s", "config"):
        assert key in t4["provenance"]
    assert main(["robustness", "--preset", "smoke", "--conditions", "nominal,moon gravity"]) == 2


# ---- report ------------------------------------------------------------------------------------
def _r(name, controller, obs, v_max, sr, cont, n=5, label=None, cond=None):
    st = lambda m: {"mean": m, "std": 0.0, "per_seed": [m] * n}
    row = {"name": name, "controller": controller, "obs": obs, "v_max": v_max, "SR": st(sr),
           "SE_mm": st(1.0), "CONT_s": st(cont), "CLIT_s": st(1.0), "FR": st(0.0)}
    if label:
        row.update(controller_label=label, condition=cond)
    return row


def _t3(lqr_sr, lqr_cont):
    subs = {"pid": (80.0, 2.5), "pid+vz": (82.0, 2.4), "pid+vz+beam": (100.0, 1.5),
            "pid+vz+beam+vb": (100.0, 1.5), "full": (100.0, 1.5)}
    rows = [_r(f"RL ({o} obs), v_max 0.5", "rl", o, 0.5, *v) for o, v in subs.items()]
    rows.append(_r("LQR (full obs), v_max 0.5", "lqr", "full", 0.5, lqr_sr, lqr_cont, n=1))
    return {"rows": rows}


def test_table3_sentences_are_computed():
    s = findings.table3(None, _t3(100.0, 1.55))
    assert "level with" in s[0] and "information, not the nonlinearity" in s[0]
    assert "is `pid+vz+beam`" in s[1] and "clear gain(s): `pid+vz` -> `pid+vz+beam`." in s[1]
    assert "itself" not in s[1]
    # Margins are not transitive: pid+vz is worse than full, pid+vz+beam level with full, but
    # pid+vz -> pid+vz+beam is level too. The sentence must name the real gain and say so.
    t3 = _t3(100.0, 1.55)
    cont = {"pid": 2.5, "pid+vz": 1.38, "pid+vz+beam": 1.30, "pid+vz+beam+vb": 1.30, "full": 1.24}
    for r in t3["rows"]:
        if r["controller"] == "rl":
            n = len(r["SR"]["per_seed"])  # the verdicts read the per-seed values
            sr = 83.0 if r["obs"] == "pid" else 100.0
            r["SR"] = {"mean": sr, "std": 0.0, "per_seed": [sr] * n}
            r["CONT_s"] = {"mean": cont[r["obs"]], "std": 0.0, "per_seed": [cont[r["obs"]]] * n}
    s = findings.table3(None, t3)
    assert "is `pid+vz+beam`" in s[1] and "clear gain(s): `pid` -> `pid+vz`;" in s[1]
    assert "`pid+vz` -> `pid+vz+beam` is itself level" in s[1]
    s = findings.table3(None, _t3(50.0, 6.0))
    assert "worse than" in s[0] and "nonlinear policy adds" in s[0]
    assert all("cannot be judged" in x for x in findings.table3(None, None))


def test_table4_sentences_are_computed():
    """A grid's cells are joined by row key and shown by the key's label (the rows' own
    labels here are other text: a renamed label changes nothing)."""
    rows = [_r("a", "rl", "full", 0.5, 100.0, 1.2, label="RL", cond="nominal"),
            _r("b", "pid", "pid", 0.1, 100.0, 2.3, n=1, label="PID", cond="nominal"),
            _r("c", "rl", "full", 0.5, 60.0, 5.0, label="RL", cond="rope +20%"),
            _r("d", "pid", "pid", 0.1, 62.0, 5.0, n=1, label="PID", cond="rope +20%")]
    for r in rows:
        r["tag"] = ""  # the key written whole, as new rows carry it
    s = findings.table4({"rows": rows})
    assert "mean SR 80.0%" in s[0] and "worst: rope +20% (60.0%)" in s[0]
    assert ("**RL (full obs), v_max 0.5 vs PID, v_max 0.1**: better in 1, level in 1, worse in 0 "
            "of 2 conditions.") == s[2]
    md = report.table4_md({"rows": rows})
    assert "| rope +20% | 60.0 / 5.00 | 62.0 / 5.00 |" in md
