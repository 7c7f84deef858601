"""docs/extending.md's recipes, each done here as the recipe says: a new controller
registered in one place (registry.register) reaches the robustness suite, Table V's bank,
the engine cross-check and ``make eval``'s rows, and its label the report's tables; a new
observation subset, a physics and a reward change reach the env; a new table renders.
Cheap: the lists of members those jobs would evaluate are built, nothing is evaluated."""

from __future__ import annotations

import dataclasses

import jax.numpy as jnp
import numpy as np
import pytest

from ballbeam_mjx import env as envlib, observation, registry, results
from ballbeam_mjx.config import EnvConfig, EvalConfig, RewardConfig, TaskConfig
from ballbeam_mjx.control.base import Controller
from ballbeam_mjx.design import controllers, lqr_design, pid_search
from ballbeam_mjx.design.sensor_noise import FILTERED_GAINS_PATH
from ballbeam_mjx.env import BallBeamEnv
from ballbeam_mjx.experiments import conditions, recheck, report, sensing_table, sim2sim
from ballbeam_mjx.observation import IDX

CAPS = (0.1, 0.5)


# ---- recipe 1: a new controller --------------------------------------------------------------
def proportional(dt: float) -> Controller:
    """The toy law a = -kp * e: no state, reads e only."""
    return Controller(name="toy_p", init=lambda kp, obs: (),
                      act=lambda kp, state, obs: (-kp * obs[IDX.e], state))


def load_toy(path=None) -> dict:
    """Its "committed file": one gain per cap."""
    return {c: jnp.float32(2.0 * c) for c in CAPS}


TOY = registry.Entry("toy_p", "Toy P", obs="full", factory=proportional, load=load_toy,
                     tables={registry.ROBUSTNESS: registry.RL_CAP,
                             registry.SENSING: registry.EVERY, registry.SIM2SIM: registry.EVERY},
                     row_field="kp", row_params=lambda row: jnp.float32(row["kp"]))


@pytest.fixture
def toy():
    """The toy registered for one test only: no global state leaks into the next."""
    with registry.registered(TOY) as entry:
        yield entry
    assert registry.get("toy_p") is None


def test_a_registered_controller_enters_every_table(toy, tmp_path):
    env_cfg = EnvConfig()
    suite = controllers.suite(env_cfg, controllers.load(registry.ROBUSTNESS))
    assert [m.key.controller for m in suite] == ["rl", "pid", "lqr", "toy_p"]
    assert suite[-1].v_max == suite[0].v_max == 0.5  # RL_CAP: at the RL row's cap
    assert suite[-1].key.label == "Toy P (full obs), v_max 0.5"

    runs, members = sensing_table.controllers(
        env_cfg, {"pid_filtered": FILTERED_GAINS_PATH}, controllers.POLICY_PATH, tmp_path)  # tmp_path: no noise-trained policies
    assert [r.v_max for r in runs if r.kind == "toy_p"] == list(CAPS)  # EVERY cap
    assert "toy_p" in sensing_table.kinds_of_bank() and members["toy_p"].name == "toy_p"
    kinds = [k for k in sensing_table.kinds_of_bank() if k in members]
    index, _ = sensing_table.bank_params(runs, kinds)
    assert [int(i) for i, r in zip(index, runs) if r.kind == "toy_p"] == [kinds.index("toy_p")] * 2

    groups = sim2sim.build_groups(env_cfg, controllers.POLICY_PATH, pid_search.GAINS_PATH,
                                  lqr_design.GAINS_PATH)
    assert [g.controller.name for g in groups] == ["rl", "pid", "lqr", "toy_p"]
    assert [r.name for r in groups[-1].rows] == ["Toy P (full obs), v_max 0.1",
                                                 "Toy P (full obs), v_max 0.5"]

    row = {"controller": "toy_p", "kp": 0.4, "v_max": 0.5, "name": "Toy P (full obs), v_max 0.5"}
    assert recheck.checkable(row) and not recheck.checkable(dict(row, controller="other"))


def _grid_doc(keys) -> dict:
    summary = {k: 50.0 for k in results.METRIC_KEYS}
    return {"rows": [results.key_row(k, [0], [summary], condition="nominal") for k in keys]}


def test_its_label_reaches_the_report(toy):
    keys = [results.RowKey.of("rl", "full", 0.5), results.RowKey.of("toy_p", "full", 0.5)]
    md = report.table4_md(_grid_doc(keys))
    assert "| Toy P (full obs), v_max 0.5: SR % / CONT s |" in md.splitlines()[0]
    row = results.key_row(keys[1], [0], [{k: 1.0 for k in results.METRIC_KEYS}])
    assert results.label(row) == "Toy P (full obs), v_max 0.5"
    assert results.row_key(row) == keys[1]  # the label parses back to its key


def test_registration_is_checked_and_undone():
    with pytest.raises(ValueError, match="registered"):
        registry.register(dataclasses.replace(TOY, name="pid"))
    with pytest.raises(ValueError, match="no table"):
        registry.register(dataclasses.replace(TOY, tables={"table9": registry.EVERY}))
    with pytest.raises(ValueError, match="builtin"):
        registry.unregister("lqr")
    with registry.registered(TOY):
        assert registry.label("toy_p") == "Toy P"
    assert registry.get("toy_p") is None and registry.label("toy_p") == "toy_p"


def test_every_builtin_reference_resolves():
    """The builtins name their functions by "module:attribute" (registry.py says why): a
    renamed function fails here, not in a GPU run."""
    for e in registry.entries():
        for what in ("factory", "load", "row_params", "row_fields"):
            ref = getattr(e, what)
            if ref is not None:
                assert callable(registry.resolve(ref)), (e.name, what)
                assert ".experiments." not in str(ref)  # the library never calls a job


# ---- recipe 2: a new env variant -------------------------------------------------------------
def test_a_new_observation_subset_is_what_the_env_shows_the_actor(monkeypatch):
    new = observation.Subset("pid+theta", observation.PID.fields + ("theta",))
    monkeypatch.setitem(observation.SUBSETS, new.name, new)
    env = BallBeamEnv(EnvConfig(task=dataclasses.replace(TaskConfig(), obs=new.name)))
    assert env.obs_size == 4 and env.reset_to(0.3).obs.shape == (4,)
    full = jnp.arange(observation.SIZE, dtype=jnp.float32)  # each field its own position
    shown = observation.actor_input(full, new.mask(), env.obs_idx)
    assert shown.tolist() == [float(observation.index(f)[0]) for f in new.fields]


def test_a_physics_change_reaches_the_model(env):
    ph = env.cfg.physics
    heavier = env.with_config(physics=dataclasses.replace(ph, ball_mass=1.3 * ph.ball_mass))
    added = float(heavier.mj_model.body_mass.sum() - env.mj_model.body_mass.sum())
    assert added == pytest.approx(0.3 * ph.ball_mass, rel=1e-6)


def test_a_reward_change_from_the_command_line_reaches_the_reward():
    from ballbeam_mjx import cli
    s = cli._settings(cli.build_parser().parse_args(["train", "--set", "reward.k1=8"]))
    base = RewardConfig()
    e, v_b, v_cmd, a = (jnp.float32(x) for x in (0.1, 0.02, 0.01, 0.001))
    reward = lambda rw: float(envlib.reward_sum(rw, envlib.reward_terms(
        rw, e, v_b, v_cmd, a, jnp.bool_(False), jnp.float32(0.01))))
    assert s.reward.k1 == 8.0
    assert reward(s.reward) - reward(base) == pytest.approx(-(8.0 - base.k1) * 0.1**2, rel=1e-4)


# ---- recipe 3: a new table -------------------------------------------------------------------
def test_a_new_condition_table_is_written_and_rendered(tmp_path):
    conds = (conditions.Condition("nominal"), conditions.sensors("noise x2", 2.0))
    key = results.RowKey.of("lqr", "full", 0.5)
    runs = [conditions.Run(key)]
    per_ep = {k: np.full((1, 2, 4), 0.0 if k == "FR" else 1.0) for k in results.METRIC_KEYS}
    per_ep["SR"] = np.asarray([[[1, 1, 1, 1], [1, 0, 1, 0]]], float)
    rows = conditions.grid_rows(runs, per_ep, conds, lambda c: {"noise": c.noise})
    prov = results.provenance({"conditions": [dataclasses.asdict(c) for c in conds]}, 0.0)
    doc = results.write_table(tmp_path / "table6.json", "table6", rows, EvalConfig(episodes=4),
                              0.5, prov)
    md = report.table4_md(doc).splitlines()
    assert md[0] == "| condition | LQR (full obs), v_max 0.5: SR % / CONT s |"
    assert md[2:] == ["| nominal | 100.0 / 1.00 |", "| noise x2 | 50.0 / 1.00 |"]
    assert [r["noise"] for r in doc["rows"]] == [0.0, 2.0]
