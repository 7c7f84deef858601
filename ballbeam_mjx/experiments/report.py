"""``make report``: experiments/results/REPORT.md and the README's results block from the
result JSON files. Rendering only: the paper's numbers come from published.py, the verdicts
from hypotheses.py and the other sentences from findings.py, all pure functions of the
tables; nothing here judges, and no sentence here is written by hand about a result.
"""

from __future__ import annotations

import json
import re
from pathlib import Path
from typing import Optional

from .. import results
from ..design import cmaes_tune
from . import decomposition, drift, findings, hypotheses, plots, recheck
from .hypotheses import FULL
from .published import PAPER_T1, PAPER_T2, paper_key

KEYS = results.METRIC_KEYS


def load(path: Path) -> Optional[dict]:
    """A result document, or None where the file is missing or unreadable."""
    try:
        return json.loads(Path(path).read_text())
    except (OSError, json.JSONDecodeError):
        return None


def load_tables(results_dir: Path, names=("table1", "table2", "table3")) -> list:
    """The named tables of a results folder (None for each one missing), in order."""
    return [load(Path(results_dir) / f"{n}.json") for n in names]


def _fmt(stat: dict, prec: int) -> str:
    if len(stat["per_seed"]) > 1:
        return f"{stat['mean']:.{prec}f} ± {results.stat(stat['per_seed'])['std']:.{prec}f}"
    return f"{stat['mean']:.{prec}f}"


def _paper(value, prec: int) -> str:
    if isinstance(value, tuple):
        return f"{value[0]:.{prec}f} ± {value[1]:.{prec}f}"
    return f"{value:.{prec}f}"


def table_md(doc: dict, paper: dict) -> str:
    lines = ["| controller | SR % | SE mm | CONT s | CLIT s | FR % | paper SR % | paper SE mm | paper CONT s | paper CLIT s |",
             "|---|---|---|---|---|---|---|---|---|---|"]
    for r in doc["rows"]:
        ours = [_fmt(r[k], p) for k, p in zip(KEYS, (1, 3, 3, 3, 1))]
        pk = paper_key(r, paper)
        theirs = [_paper(v, p) for v, p in zip(paper[pk], (1, 3, 3, 3))] if pk else ["–"] * 4
        mark = " (training failed)" if results.training_failed(r) else ""
        lines.append(f"| {results.label(r)}{mark} | " + " | ".join(ours + theirs) + " |")
    return "\n".join(lines)


def table3_md(t3: dict) -> str:
    lines = ["| controller | actor inputs | env steps per seed | SR % | SE mm | CONT s | CLIT s | FR % |",
             "|---|---|---|---|---|---|---|---|"]
    for r in t3["rows"]:
        inputs = ", ".join(r.get("actor_inputs") or ([FULL] if r["obs"] == "full" else [r["obs"]]))
        ours = [_fmt(r[k], p) for k, p in zip(KEYS, (1, 3, 3, 3, 1))]
        n = r.get("env_steps_per_seed")
        steps = "–" if not n else f"{n / 1e6:.1f}M" if n >= 1e5 else f"{int(n):,}"
        lines.append(f"| {results.label(r)}{', from ' + r['source'] if r.get('source') else ''} | "
                     f"{inputs} | {steps} | " + " | ".join(ours) + " |")
    return "\n".join(lines)


def table4_md(t4: dict) -> str:
    keys, conds, cell = results.grid(t4["rows"])
    failed = findings.failed_keys(t4)
    shown = lambda k: k.label + (" (training failed)" if k in failed else "")
    lines = ["| condition | " + " | ".join(f"{shown(k)}: SR % / CONT s" for k in keys) + " |",
             "|---|" + "---|" * len(keys)]
    for c in conds:
        vals = [(f"{cell[(k, c)]['SR']['mean']:.1f} / {cell[(k, c)]['CONT_s']['mean']:.2f}"
                 if (k, c) in cell else "–") for k in keys]
        lines.append(f"| {c} | " + " | ".join(vals) + " |")
    return "\n".join(lines)


def _prov_line(doc: dict) -> str:
    p = doc.get("provenance", {})
    commit = str(p.get("git_commit", "?"))
    commit = commit[:12] + ("+dirty" if commit.endswith("+dirty") else "")
    return (f"_{p.get('command', '?')} at {commit} on {p.get('device', '?')}, "
            f"jax {p.get('jax', '?')}, mujoco {p.get('mujoco', '?')}, {p.get('created', '?')}_")


def provenance_lines(doc: dict) -> list[str]:
    """Where a table's rows were made: the file's line when every row was made by the call
    that wrote the file; else one line per call, naming its rows (rows merged from several
    jobs, e.g. Table I's PID and RL rows, Table III's LQR and RL rows)."""
    made = {}
    for r in doc["rows"]:
        line = _prov_line({"provenance": r["provenance"]}) if r.get("provenance") else _prov_line(doc)
        made.setdefault(line, []).append(results.label(r))
    if len(made) <= 1:
        return [_prov_line(doc)]
    return [f"{', '.join(names)}: {line}" for line, names in made.items()]


HEADER = (
    "Evaluation: 1000 episodes of 10 s from a fixed seed, p_g = 0.5 m; RL rows are "
    "mean ± sample std (ddof 1) over training seeds. Verdicts compare 95% intervals: "
    "over training seeds the Student-t interval of the mean; for a one-run row (PID, "
    "LQR) Wilson's interval of its SR over the 1000 episodes (a bootstrap over them "
    "for CONT) widened to its values on 3 further evaluation sets where recorded. A "
    f"difference counts when the means differ by more than {results.SR_MARGIN:g} SR points "
    f"(or CONT by {100 * results.CONT_MARGIN:g}%) and the intervals do not overlap. A trained "
    f"row whose every seed ends early in at least {results.FAILED_FR:g}% of the nominal "
    "episodes is a failed training: marked, and in no verdict. FR is the early-termination "
    "rate (the paper's hidden column). Paper numbers: the paper's Tables I and II (Isaac Lab "
    "physics; ours is MuJoCo-MJX).")


def _bullets(sentences) -> list[str]:
    return [f"- {s}" for s in sentences] + [""]


def _paper_part(t1, t2, t3) -> list[str]:
    """Tables I and II beside the paper's numbers, and the hypotheses."""
    parts = []
    if t1:
        parts += ["## Table I: RL (full observation) vs PID", "", table_md(t1, PAPER_T1), ""]
        parts += provenance_lines(t1) + [""]
        budgets = [f"{results.label(r)}: {r['budget']}." for r in t1["rows"] if r.get("budget")]
        budgets += [f"{results.label(r)}: gains found by {r['tuner']} (`make tune-pid-cmaes-gpu`), "
                    "which beat the gain search's beyond the intervals." for r in t1["rows"]
                    if r.get("tuner")]
        parts += budgets + ([""] if budgets else [])
        trainers = findings.trainers(t1)
        parts += _bullets(trainers) if trainers else []
    if t2:
        parts += ["## Table II: RL with PID-equivalent actor inputs (privileged critic, curriculum)",
                  "", table_md(t2, PAPER_T2), ""] + provenance_lines(t2) + [""]
    return parts + ["## Hypotheses", ""] + _bullets(hypotheses.sentences(t1, t2, t3))


def _interval_text(row: dict, key: str, prec: int) -> str:
    lo, hi = results.interval(row, key)
    return f"{row[key]['mean']:.{prec}f} [{lo:.{prec}f}, {hi:.{prec}f}]"


def _failed_mark(step) -> str:
    return " (training failed)" if step.status == decomposition.FAILED else ""


def ladder_md(steps) -> str:
    """One cap's ladder (decomposition.ladder) as a table: each step's row, how it was made,
    SR and CONT with the intervals the verdicts read, or what is missing and its target."""
    lines = ["| step | row | made by | SR % [95%] | CONT s [95%] |", "|---|---|---|---|---|"]
    for i, s in enumerate(steps, 1):
        if s.row is None:
            lines.append(f"| {i}. {s.what} | missing: {s.target} | – | – | – |")
            continue
        lines.append(f"| {i}. {s.what} | {results.label(s.row)}{_failed_mark(s)} | {s.how} | "
                     f"{_interval_text(s.row, 'SR', 1)} | {_interval_text(s.row, 'CONT_s', 2)} |")
    return "\n".join(lines)


def ladders_md(ladders: dict) -> str:
    """Every cap's ladder in one table, a column per cap (the README's short form of the
    per-cap tables): each step's SR and CONT with their intervals, or "missing"."""
    caps = list(ladders)
    lines = ["| step | " + " | ".join(f"{hypotheses.cap_label(c)}: SR % / CONT s" for c in caps)
             + " |", "|---|" + "---|" * len(caps)]
    for i, what in enumerate(s.what for s in ladders[caps[0]]):
        cells = []
        for cap in caps:
            s = ladders[cap][i]
            cells.append("missing" if s.row is None else f"{_interval_text(s.row, 'SR', 1)} / "
                         f"{_interval_text(s.row, 'CONT_s', 2)}{_failed_mark(s)}")
        lines.append(f"| {i + 1}. {what} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


LADDER_FIGURE = "gap_ladder.png"


def _decomposition_part(t1, t2, cma, short: bool = False) -> list[str]:
    """The RL-PID gap per cap (decomposition.py): the ladder tables (``short``: one table,
    a column per cap, the rows named in REPORT.md), the rows still missing and the targets
    that make them, and the verdicts read off the ladder."""
    ladders = decomposition.decompose(t1, t2, cma)
    parts = ["## The gap decomposition: tuning, a nonlinear map, information", "",
             "Per cap, from a hand-tuned PID to RL on the full observation, one change a step "
             "(experiments/decomposition.py; figure: " + LADDER_FIGURE + "). Intervals: "
             "95%, as the verdicts read them. A missing step is not estimated.", ""]
    if short and ladders:
        parts += [ladders_md(ladders), "", "Each step's row and how it was made: "
                  "[REPORT.md](experiments/results/REPORT.md).", ""]
    for cap, steps in ({} if short else ladders).items():
        parts += [f"### {hypotheses.cap_label(cap)}", "", ladder_md(steps), ""]
    gone = decomposition.missing(ladders)
    if gone:
        parts += ["Missing rows, and the make target that makes each:", ""] + _bullets(gone)
    # split seeds in REPORT.md's ladders; the README's short form keeps to its one table
    split = [] if short else decomposition.split_seeds(ladders)
    if split:
        parts += ["Steps whose seeds split (the interval is that split):", ""] + _bullets(split)
    return parts + ["Verdicts from the ladder:", ""] + _bullets(decomposition.sentences(ladders))


def _beyond_part(t1, t3, t4) -> list[str]:
    """Tables III and IV with their findings."""
    parts = ["## Beyond the paper", ""] if (t3 or t4) else []
    if t3:
        parts += ["### Table III: LQR on the full observation and RL actor observation subsets",
                  "", table3_md(t3), ""] + provenance_lines(t3) + [""]
        parts += _bullets(findings.table3(t1, t3))
    if t4:
        parts += ["### Table IV: robustness (SR % / CONT s per condition)", "",
                  "Goal switch: the controllers' error histories move with the goal (bumpless), "
                  "so e' and e'' do not spike at the switch. Plant changes are the model "
                  "compiled with the changed masses and lengths (derived constants included).",
                  "", table4_md(t4), ""] + provenance_lines(t4) + [""]
        parts += _bullets(findings.table4(t4))
    return parts


def build(results_dir: Path = results.RESULTS_DIR, short: bool = False) -> str:
    """REPORT.md's text from the result files of ``results_dir`` (``short``: the README's
    form, the gap decomposition in one table)."""
    results_dir = Path(results_dir)
    t1, t2, t3, t4 = load_tables(results_dir, ("table1", "table2", "table3", "table4"))
    parts = ["# Results report", "",
             "Generated by `make report` from the JSON files in this folder; do not edit by hand.",
             HEADER, ""]
    parts += _paper_part(t1, t2, t3) + _decomposition_part(t1, t2, load(cmaes_tune.PATH), short)
    parts += _beyond_part(t1, t3, t4) + _table5_part(results_dir)
    s2s = load(results_dir / "sim2sim.json")
    if s2s:
        parts += [f"### Engine cross-check: MJX vs MuJoCo's C engine ({s2s['eval']['episodes']} "
                  "evaluation episodes each)", ""]
        parts += _bullets(findings.sim2sim(s2s)) + [_prov_line(s2s), ""]
    return "\n".join(parts + _drift_part(results_dir) + _sensitivity_part(results_dir))


def _drift_part(results_dir: Path) -> list[str]:
    """The committed rows whose recorded config today's presets no longer give (drift.py)."""
    old = drift.stale(results_dir)
    if not old:
        return ["### Rows and today's presets", "",
                "Every committed row's recorded config is what its make target's preset gives "
                "today (drift.py; `make eval` runs the same check).", ""]
    return ["### Rows made with a config today's presets no longer give", "",
            "Each row's recorded config against its make target's preset today (`make eval` "
            "prints the same list; the rows stand as made until regenerated):", ""] + _bullets(
        drift.describe(s) for s in old)


def sensitivity_md(doc: dict) -> str:
    """make eval's records (recheck.write_records) as a table: per row its re-evaluation
    beside the committed SR, the flipped episodes that explain the difference, and where
    measured its span under rounding-level parameter moves, in flips against the bound."""
    bound = doc["max_span_share"]
    lines = ["| table | row | SR re-evaluated | flips | SR / CONT s under rounding | span flips | verdict |",
             "|---|---|---|---|---|---|---|"]
    for r in doc["records"]:
        if "got" not in r:  # a copy of another table's row
            lines.append(f"| {r['table']} | {r['name']} | – | – | – | – | "
                         + ("matches its source" if r["ok"] else f"stale: {r.get('stale')}") + " |")
            continue
        span = r.get("perturbed")
        shown = (f"{span['SR'][0]:.1f}-{span['SR'][1]:.1f} / {span['CONT_s'][0]:.3f}-"
                 f"{span['CONT_s'][1]:.3f}") if span else "not measured (within the allowance)"
        flips = f"{r['span_flips']:.1f}" if span else "–"
        verdict = ("uncheckable (chaotic: wider than the bound)" if r.get("chaotic") else
                   {None: "not compared", True: "matches", False: "differs"}[r["ok"]])
        lines.append(f"| {r['table']} | {r['name']} | {r['got']['SR']:.1f} | {r['flips']:.1f} | "
                     f"{shown} | {flips} | {verdict} |")
    return "\n".join(lines) + (f"\n\nA span vouches for a committed value when it is at most "
                                f"{1000 * bound:g} flips wide per 1000 episodes "
                                "(recheck.MAX_SPAN_SHARE); a wider one, with the committed "
                                "value inside it, leaves the row uncheckable by re-evaluation "
                                "(rounding alone moves it further).")


def _sensitivity_part(results_dir: Path) -> list[str]:
    """Each row's rounding sensitivity as make eval measured it, or where to get it."""
    head = ["### Rounding sensitivity (`make eval`)", ""]
    doc = load(Path(results_dir) / recheck.SENSITIVITY_FILE)
    if not doc:
        return head + [f"No records yet: `make eval` re-evaluates every committed row and writes "
                       f"experiments/results/{recheck.SENSITIVITY_FILE} (each row's flips, and "
                       "its span under parameters x (1 ± 1e-6, 2e-6) where it is outside the "
                       "allowance).", ""]
    return head + [sensitivity_md(doc), "", _prov_line(doc), ""]


def _table5_part(results_dir: Path) -> list[str]:
    """Table V, its findings, and the diagnosis of its baselines on PID's information."""
    t5 = load(results_dir / "table5.json")
    if not (t5 and t5.get("rows")):
        return []
    parts = ["### Table V: sensing noise and latency (SR % / CONT s)", "",
             "Noise x1: 1 mm on e, 0.01 m/s on v_b, 5 mrad on theta, 0.05 rad/s on omega; "
             "e' and e'' from the noisy e; the same noise draws for every controller; SR "
             "on the true e.", "", table4_md(t5), ""] + provenance_lines(t5) + [""]
    parts += _bullets(findings.table5(t5))
    doc = load(results_dir / "noise_diagnosis.json")
    diagnosis = findings.noise_diagnosis(doc)
    if diagnosis:
        parts += ["Why the baselines on PID's information failed (`make noise-diagnosis`, "
                  "200 training-like episodes):", ""] + _bullets(diagnosis) + [_prov_line(doc), ""]
    return parts


README_START, README_END = "<!-- report:start -->", "<!-- report:end -->"
README_MORE = ("Beyond the paper (LQR, observation subsets, robustness, sensor noise and "
               "noise-trained RL (Table V), the engine cross-check): "
               "[REPORT.md](experiments/results/REPORT.md).")


def write(results_dir: Path = results.RESULTS_DIR, readme: Optional[Path] = None) -> Path:
    """Write REPORT.md and the figures drawn from the tables alone (noise_sr.png); with
    ``readme``, also replace the README's report block with it."""
    text = build(results_dir)
    path = Path(results_dir) / "REPORT.md"
    results.atomic_write_bytes(path, text.encode())
    t1, t2 = load_tables(results_dir, ("table1", "table2"))
    plots.ladders(decomposition.decompose(t1, t2, load(cmaes_tune.PATH)),
                  Path(results_dir) / LADDER_FIGURE)
    t5 = load(Path(results_dir) / "table5.json")
    if t5 and t5.get("rows"):
        plots.noise_sr_of_table(t5, Path(results_dir) / "noise_sr.png")
    if readme is not None and Path(readme).is_file():
        old = Path(readme).read_text()
        if README_START in old and README_END in old:
            head, rest = old.split(README_START, 1)
            _, tail = rest.split(README_END, 1)
            body = build(results_dir, short=True).split("\n", 3)[3]  # without the title lines
            if "\n## Beyond the paper" in body:  # the README keeps the paper's part
                body = body.split("\n## Beyond the paper")[0] + "\n" + README_MORE
            body = re.sub(r"\n(#+) ", r"\n#\1 ", body)  # nested under the README's "Results"
            new = f"{head}{README_START}\n{body.strip()}\n{README_END}{tail}"
            results.atomic_write_bytes(Path(readme), new.encode())
    return path
