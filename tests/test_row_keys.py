"""Result rows are keyed by (controller, obs, cap, actor, tag) (results.RowKey): tables
merge, the report joins and the reuse checks match rows by it; the label a row is shown by
comes from the key, and renaming it breaks no join."""

from __future__ import annotations

import json
import shutil

import pytest

from ballbeam_mjx import results
from ballbeam_mjx.config import EvalConfig
from ballbeam_mjx.experiments import report
from ballbeam_mjx.results import RowKey, row_key

TABLES = ("table1.json", "table2.json", "table3.json", "table4.json", "table5.json", "sim2sim.json")
STAT = {"mean": 1.0, "std": 0.0, "ci95": [1.0, 1.0], "per_seed": [1.0]}


def _rows(name):
    return json.loads((results.RESULTS_DIR / name).read_text())["rows"]


@pytest.mark.parametrize("table", TABLES)
def test_the_committed_rows_keys_give_their_labels(table):
    rows = _rows(table)
    for r in rows:
        assert row_key(r).label == (r.get("controller_label") or r["name"].split(" | ")[0])
    assert len({results.join_key(r) for r in rows}) == len(rows)  # one key per row


def test_keys_of_old_and_new_rows():
    brax = next(r for r in _rows("table1.json") if r.get("trainer"))
    assert row_key(brax) == RowKey("brax_ppo", "full", 0.5, "mlp", "stock")
    noisy = next(r for r in _rows("table5.json") if r.get("memory"))
    assert row_key(noisy).tag == "noise-trained, memory 4"
    robust = _rows("table4.json")[0]  # an RL row written before the actor was recorded
    assert row_key(robust) == RowKey("rl", "full", 0.5, "mlp", "")
    key = RowKey.of("rl", "pid", "inf", "linear", "zero-initialised")
    row = results.key_row(key, [0], [{k: 1.0 for k in results.METRIC_KEYS}])
    assert (row["name"], row["tag"], row["v_max"]) == (
        "RL linear (pid obs, zero-initialised), no cap", "zero-initialised", None)
    assert row_key(dict(row, name="anything")) == key  # a written key wins over the name
    grid = results.key_row(RowKey.of("pid", "pid", 0.1), [0], [{k: 1.0 for k in results.METRIC_KEYS}],
                           condition="noise x1")
    assert (grid["name"], grid["controller_label"]) == ("PID, v_max 0.1 | noise x1", "PID, v_max 0.1")


def _row(key: RowKey, name: str, sr: float, **extra) -> dict:
    return dict(results.key_row(key, [0], [{k: sr for k in results.METRIC_KEYS}], **extra),
                name=name)


def test_a_table_merges_by_key_not_by_name(tmp_path):
    path, ev = tmp_path / "t.json", EvalConfig()
    pid, lin = RowKey.of("pid", "pid", 0.1), RowKey.of("rl", "pid", 0.1, "linear")
    results.write_table(path, "t", [_row(pid, "PID, v_max 0.1", 1.0), _row(lin, "L", 2.0)],
                        ev, 0.5, {})
    # the same row under another display name replaces it; another tag is another row
    tagged = lin._replace(tag="zero-initialised")
    doc = results.write_table(path, "t", [_row(pid, "renamed PID", 3.0), _row(tagged, "L", 4.0)],
                              ev, 0.5, {})
    got = {row_key(r): r["SR"]["mean"] for r in doc["rows"]}
    assert got == {lin: 2.0, pid: 3.0, tagged: 4.0}
    doc = results.write_table(path, "t", [_row(pid, "x", 5.0, condition="nominal")], ev, 0.5, {})
    assert len(doc["rows"]) == 4  # a condition grid's cell is its own row


def test_a_row_whose_policy_file_is_rewritten_leaves_the_table(tmp_path):
    """A new row whose policy goes to an old row's file replaces that row whatever its key
    (the file holds the new policy now), as when a condition is renamed between runs."""
    path, ev = tmp_path / "t.json", EvalConfig()
    old, new = RowKey.of("rl", "pid", 0.1, "linear"), RowKey.of("rl", "pid", 0.1, "linear", "zero-initialised")
    other = RowKey.of("rl", "pid", 0.3, "linear")
    results.write_table(path, "t", [_row(old, "L", 1.0, policy="p/a.msgpack"),
                                    _row(other, "M", 2.0, policy="p/b.msgpack")], ev, 0.5, {})
    doc = results.write_table(path, "t", [_row(new, "L", 3.0, policy="p/a.msgpack")], ev, 0.5, {})
    assert {row_key(r): r["policy"] for r in doc["rows"]} == {other: "p/b.msgpack", new: "p/a.msgpack"}


def test_renaming_every_label_changes_no_join_in_the_report(tmp_path):
    """The report from the committed tables with every display name replaced (their keys
    written whole, as new rows carry them) is the report from the committed tables."""
    for name in TABLES:
        doc = json.loads((results.RESULTS_DIR / name).read_text())
        for i, r in enumerate(doc["rows"]):
            r["tag"] = row_key(r).tag
            r["name"] = f"renamed {i}"
            if "controller_label" in r:
                r["controller_label"] = "renamed"
        (tmp_path / name).write_text(json.dumps(doc))
    for name in ("noise_diagnosis.json", "rounding_sensitivity.json"):
        shutil.copy(results.RESULTS_DIR / name, tmp_path / name)
    assert report.build(tmp_path) == report.build(results.RESULTS_DIR)
