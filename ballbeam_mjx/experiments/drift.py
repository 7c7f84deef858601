"""Committed rows against what their make target would use today: the drift check.

A result row records the config it was made with (its provenance). The presets move on
(a preset renamed, a budget or a monitoring interval changed, a new training option), and a
row made before the move no longer is what ``make TARGET`` makes now. This module compares
each committed row's recorded config with the config of the preset its command names, as
presets.py holds it today, and lists every row that differs with the fields that differ
(`make eval` prints the list, REPORT.md shows it). Pure functions of the documents and the
presets; nothing is re-run.

What is compared, per kind of row:
- RL rows (Tables I, II, III, V): every TrainConfig field of the job's preset (Table I and
  III and the committed policy in Table V: TRAIN; Table II: the ablation plan's training;
  Table V's noise-trained rows: the sensing preset's), read from the row's provenance or
  its policy file's sidecar, except the ones a row's variant sets for itself (curriculum,
  actors, seeds, history), and that the row's own actor is among the actors its program
  recorded;
- PID rows (Table I) and pid_gains.json: the search config against PID_SEARCH of the preset
  recorded (a preset name that now means another search shows here);
- LQR rows (Table III): the design preset against LQR's;
- every row (Tables I-V): the solver limits and the Cholesky (library or straight-line)
  of the physics it was made with against today's defaults (PhysicsConfig) on its device.
"""

from __future__ import annotations

import json
import re
from pathlib import Path
from typing import NamedTuple, Optional

from .. import paths, results
from ..config import REPO_ROOT, PhysicsConfig, to_dict
from ..env import straight_line_linalg
from . import presets

VARIANT_FIELDS = {"curriculum", "actors", "seeds", "num_seeds", "history"}  # per run or program


class Stale(NamedTuple):
    """A committed row (or file) whose recorded config differs from today's: ``fields`` maps
    each differing field to (recorded, today)."""
    where: str
    row: str
    preset: str
    fields: dict


def preset_of(command: str) -> str:
    """The preset a recorded command ran: ``--preset X``, else gpu for a GPU target
    (``make X-gpu``, ``make paper-gpu``), else cpu."""
    found = re.search(r"--preset[ =](\S+)", command or "")
    if found:
        return found.group(1).strip("'\"")
    return "gpu" if re.search(r"make \S+-gpu", command or "") else "cpu"


def hypothesis_of(command: str) -> str:
    found = re.search(r"(?:--hypothesis |H=)(\S+)", command or "")
    return found.group(1).strip("'\"") if found else "all"


def differ(recorded: dict, today: dict, skip=()) -> dict:
    """{field: (recorded, today)} over today's fields (JSON-normalised), ``skip`` left out."""
    norm = lambda v: json.loads(json.dumps(v, default=str))
    return {k: (recorded.get(k), norm(v)) for k, v in today.items()
            if k not in skip and norm(recorded.get(k)) != norm(v)}


def _expected_train(table: str, row: dict, prov: dict):
    preset = preset_of(prov.get("command", ""))
    if table == "table2":
        plan = presets.ABLATION.get((preset, hypothesis_of(prov.get("command", "")))) \
            or presets.ABLATION.get(preset)
        return preset, plan.train if plan else presets.TRAIN.get(preset)
    if table == "table5" and row.get("noise_trained"):  # the others: Table I's policy
        sensing = presets.SENSING.get(preset)
        return preset, sensing.train if sensing else None
    return preset, presets.TRAIN.get(preset)


def _sidecar_train(row: dict) -> Optional[dict]:
    """The training config a row's policy file records (its .json sidecar), where the row's
    own provenance holds none (Table V's noise-trained rows)."""
    if not row.get("policy"):
        return None
    try:
        side = json.loads((REPO_ROOT / row["policy"]).with_suffix(".json").read_text())
    except (OSError, json.JSONDecodeError):
        return None
    return side.get("train")


def rl_row(table: str, row: dict, prov: dict) -> Optional[Stale]:
    train = prov.get("config", {}).get("train") or _sidecar_train(row)
    preset, today = _expected_train(table, row, prov)
    if not train or today is None or row.get("trainer"):  # stock Brax PPO: its own config
        return None
    fields = differ(train, to_dict(today), skip=VARIANT_FIELDS)
    actor = row.get("actor", "mlp")
    if train.get("actors") is not None and actor not in train["actors"]:
        fields["actors"] = (train["actors"], f"the row's actor {actor!r} among them")
    return Stale(f"{table}.json", results.label(row), preset, fields) if fields else None


def search_config(where: str, name: str, search: dict, preset: str) -> Optional[Stale]:
    today = presets.PID_SEARCH.get(preset)
    if today is None:
        return Stale(where, name, preset, {"preset": (preset, "no such PID search preset")})
    fields = differ(search, to_dict(today))
    return Stale(where, name, preset, fields) if fields else None


def table_rows(table: str, doc: dict) -> list[Stale]:
    out = []
    for row in doc.get("rows", []):
        prov = row.get("provenance") or doc.get("provenance", {})
        config = prov.get("config", {})
        if row.get("controller") == "rl":
            found = rl_row(table, row, prov)
        elif row.get("controller") == "pid" and "search" in config:
            found = search_config(f"{table}.json", results.label(row), config["search"],
                                  config.get("preset") or preset_of(prov.get("command", "")))
        elif row.get("controller") == "lqr" and table == "table3" and "preset" in config:
            today = presets.LQR.get(preset_of(prov.get("command", "")))
            fields = differ(config["preset"], to_dict(today)) if today else {}
            found = Stale(f"{table}.json", results.label(row), "", fields) if fields else None
        else:
            found = None
        found = _with_physics(found, table, row, prov)
        out += [found] if found else []
    return out


PHYSICS_FIELDS = ("solver_iterations", "ls_iterations")  # what changes the trajectories


def _with_physics(found: Optional[Stale], table: str, row: dict, prov: dict) -> Optional[Stale]:
    """``found`` with the solver limits and the Cholesky the row was made with, where they
    are not today's defaults (PhysicsConfig) on the row's device: a row made at 4/4 is not
    what 1/1 makes, nor one made with the library's Cholesky what the straight-line one
    makes (other rounding, another training path). The unroll is left out: the same
    arithmetic."""
    recorded = (prov.get("config", {}).get("env") or {}).get("physics")
    today = {k: getattr(PhysicsConfig(), k) for k in PHYSICS_FIELDS}
    fields = {f"physics.{k}": v for k, v in differ(recorded or {}, today).items()} if recorded else {}
    if recorded:
        linalg = (results.linalg_as_run(prov),
                  straight_line_linalg(PhysicsConfig(), results.recorded_backend(prov)))
        if linalg[0] != linalg[1]:
            fields["physics.small_linalg"] = linalg
    if not fields:
        return found
    if found is None:
        return Stale(f"{table}.json", results.label(row), "", fields)
    return found._replace(fields={**found.fields, **fields})


def pid_gains_file(path: Path) -> list[Stale]:
    try:
        doc = json.loads(Path(path).read_text())
    except (OSError, json.JSONDecodeError):
        return []
    search = doc.get("provenance", {}).get("config", {}).get("search")
    preset = doc.get("preset") or preset_of(doc.get("provenance", {}).get("command", ""))
    found = search and search_config(str(Path(path).relative_to(REPO_ROOT)), "the searched gains",
                                     search, preset)
    return [found] if found else []


def stale(results_dir: Path = results.RESULTS_DIR,
          gains: Path = paths.PID_GAINS) -> list[Stale]:
    """Every committed row (and the PID gains file) whose config differs from today's."""
    out = []
    for table in ("table1", "table2", "table3", "table4", "table5"):
        path = Path(results_dir) / f"{table}.json"
        if path.is_file():
            out += table_rows(table, json.loads(path.read_text()))
    out += pid_gains_file(gains)
    return list({(s.where, s.row): s for s in out}.values())  # a condition grid's row once


def describe(s: Stale) -> str:
    fields = "; ".join(f"{k}: {_short(a)} -> {_short(b)}" for k, (a, b) in s.fields.items())
    return f"{s.where}, {s.row}" + (f" (preset {s.preset})" if s.preset else "") + f": {fields}"


def _short(v) -> str:
    text = json.dumps(v)
    return text if len(text) <= 60 else text[:57] + "..."
