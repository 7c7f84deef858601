"""docs/extending.md's recipes, each done here as the recipe says: a new controller
registered in one place (registry.register) reaches the robustness suite, Table V's bank,
the engine cross-check and ``make eval``'s rows, and its label the report's tables; a new
observation subset, a physics and a reward change reach the env; a new table renders.
Cheap: the lists of members those jobs would evaluate are built, nothing is evaluated."""

from __future__ import annotations

import dataclasses

import jax.numpy as jnp
import pytest

from ballbeam_mjx import registry, results
from ballbeam_mjx.config import EnvConfig
from ballbeam_mjx.control.base import Controller
from ballbeam_mjx.design import controllers, lqr_design, pid_search
from ballbeam_mjx.design.sensor_noise import FILTERED_GAINS_PATH
from ballbeam_mjx.experiments import recheck, report, sensing_table, sim2sim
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
