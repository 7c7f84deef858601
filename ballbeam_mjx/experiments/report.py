"""``make report``: experiments/results/REPORT.md from the result JSON files.

Tables I and II side by side with the paper's numbers (PAPER_T1/T2 below), and for each of
H1-H3 one sentence whose verdict is computed from our numbers, never written by hand;
then beyond the paper: Table III (LQR on the full state, actor observation subsets) and
Table IV (robustness), each with computed sentences.
"""

from __future__ import annotations

import json
import re
from pathlib import Path
from typing import Optional

import numpy as np

from .. import observation, results
from ..cap import VelocityCap
from ..constants import ABLATION_CAPS, PID_CAPS
from . import plots

_key = results.RowKey.of
ANY_CAP = "any"  # a paper row of a cap the paper does not give: it matches our row at any cap
PAPER_T1 = {  # row key -> (SR, SE mm, CONT s, CLIT s); RL rows as (mean, std)
    _key("rl", "full", None)._replace(cap=ANY_CAP): ((100, 0), (1.290, 0.535), (1.702, 0.117), (1.383, 0.027)),
    _key("pid", "pid", 0.1): (100, 1.919, 2.623, 2.622),
    _key("pid", "pid", 0.3): (61, 9.548, 3.508, 1.107),
    _key("pid", "pid", 0.5): (14, 30.275, 9.977, 0.952),
}
PAPER_T2 = {
    _key("rl", "pid", 0.1): ((90.360, 17.960), (5.709, 1.566), (2.038, 0.342), (1.869, 0.084)),
    _key("rl", "pid", 0.3): ((36.040, 14.702), (20.447, 11.361), (9.697, 0.321), (1.709, 0.060)),
    _key("rl", "pid", 0.5): ((7.120, 2.881), (117.454, 41.578), (9.966, 0.035), (1.617, 0.097)),
    _key("rl", "pid", None): ((2.120, 0.801), (257.910, 33.050), (10.011, 0.004), (1.733, 0.192)),
}
KEYS = ("SR", "SE_mm", "CONT_s", "CLIT_s", "FR")
# A difference counts only if it exceeds this many SR points and the 95% intervals are apart.
SR_MARGIN = 5.0
CONT_MARGIN = 0.10  # and CONT (when SR ties) by this fraction
# How :func:`compare`'s sign reads in a sentence.
_LEVEL = {1: "better than", 0: "level with", -1: "worse than"}
_STEP = {1: "better", 0: "level", -1: "worse"}


def _load(path: Path) -> Optional[dict]:
    try:
        return json.loads(Path(path).read_text())
    except (OSError, json.JSONDecodeError):
        return None


def _fmt(stat: dict, prec: int) -> str:
    if len(stat["per_seed"]) > 1:
        return f"{stat['mean']:.{prec}f} ± {results.stat(stat['per_seed'])['std']:.{prec}f}"
    return f"{stat['mean']:.{prec}f}"


def _paper(value, prec: int) -> str:
    if isinstance(value, tuple):
        return f"{value[0]:.{prec}f} ± {value[1]:.{prec}f}"
    return f"{value:.{prec}f}"


def paper_name(key: results.RowKey) -> str:
    """How docs/task.md names a paper row: its label, without the cap where it has none."""
    if key.cap != ANY_CAP:
        return key.label
    return key._replace(cap=None).label.rsplit(", ", 1)[0]


def _paper_key(row: dict, paper: dict) -> Optional[results.RowKey]:
    """The paper's row for ours: the same key, or the same at any cap (ANY_CAP)."""
    key = results.row_key(row)
    return next((k for k in (key, key._replace(cap=ANY_CAP)) if k in paper), None)


def table_md(doc: dict, paper: dict) -> str:
    lines = ["| controller | SR % | SE mm | CONT s | CLIT s | FR % | paper SR % | paper SE mm | paper CONT s | paper CLIT s |",
             "|---|---|---|---|---|---|---|---|---|---|"]
    for r in doc["rows"]:
        ours = [_fmt(r[k], p) for k, p in zip(KEYS, (1, 3, 3, 3, 1))]
        pk = _paper_key(r, paper)
        theirs = [_paper(v, p) for v, p in zip(paper[pk], (1, 3, 3, 3))] if pk else ["–"] * 4
        mark = " (training failed)" if training_failed(r) else ""
        lines.append(f"| {results.label(r)}{mark} | " + " | ".join(ours + theirs) + " |")
    return "\n".join(lines)


def _row(doc: Optional[dict], controller: str, obs: str, v_max) -> Optional[dict]:
    if not doc:
        return None
    for r in doc["rows"]:
        if r["controller"] == controller and r["obs"] == obs and r["v_max"] == v_max:
            return r
    return None


def interval(row: dict, key: str) -> list[float]:
    """The 95% interval a verdict reads for a row's metric, recomputed from what the row
    holds so that every table reads with one convention whatever wrote it: over training
    seeds the Student-t interval of the mean (results.seed_interval); a one-run row (PID, LQR)
    its interval over the evaluation episodes (Wilson's for SR) widened to the values it
    took on further evaluation sets (``eval_seed_spread``), or its point if it holds
    neither (a row written before either existed)."""
    st = row[key]
    if len(st["per_seed"]) > 1:
        return results.seed_interval(key, st["per_seed"])
    lo, hi = st.get("ci95") or [st["mean"]] * 2
    spread = st.get("eval_seed_spread") or []
    return [min([lo] + spread), max([hi] + spread)]


def old_interval(row: dict, key: str) -> list[float]:
    """The convention the verdicts used before :func:`interval`: the percentile bootstrap
    over seeds, a one-run row as its point (kept to list the verdicts that changed)."""
    return results.percentile_bootstrap(row[key]["per_seed"])


_INTERVAL = [interval]  # the convention compare() reads (changed only by with_interval)
_SEEN: list = []  # compare() records (a, b, sign) here while verdicts_under() listens


def _apart(a: dict, b: dict, key: str) -> bool:
    """The 95% intervals of the two rows' metric do not overlap."""
    (lo_a, hi_a), (lo_b, hi_b) = _INTERVAL[0](a, key), _INTERVAL[0](b, key)
    return hi_a < lo_b or hi_b < lo_a


def compare(a: dict, b: dict) -> tuple[int, str]:
    """(+1 a better, -1 b better, 0 level, why). SR decides if the means differ by more
    than SR_MARGIN points and the 95% intervals (:func:`interval`) do not overlap;
    otherwise CONT does, if it differs by more than CONT_MARGIN of the larger one and the
    intervals do not overlap."""
    mean = lambda r, k: float(np.mean(r[k]["per_seed"]))
    ci = lambda r, k, p: (lambda lo, hi: "" if lo == hi else f" [{lo:.{p}f}, {hi:.{p}f}]")(
        *_INTERVAL[0](r, k))
    d = mean(a, "SR") - mean(b, "SR")
    why = f"SR {mean(a, 'SR'):.1f}{ci(a, 'SR', 1)} vs {mean(b, 'SR'):.1f}{ci(b, 'SR', 1)}%"
    sign = 0
    if abs(d) > SR_MARGIN and _apart(a, b, "SR"):
        sign = 1 if d > 0 else -1
    else:
        ca, cb = mean(a, "CONT_s"), mean(b, "CONT_s")
        why += f", CONT {ca:.2f}{ci(a, 'CONT_s', 2)} vs {cb:.2f}{ci(b, 'CONT_s', 2)} s"
        if abs(ca - cb) > CONT_MARGIN * max(ca, cb) and _apart(a, b, "CONT_s"):
            sign = 1 if ca < cb else -1
    _SEEN.append((results.row_key(a), results.row_key(b), sign))
    return sign, why


def verdicts_under(convention, build) -> dict:
    """{(key of row a, key of row b): sign} of every comparison ``build()`` makes when the
    verdicts read intervals by ``convention`` (interval or old_interval)."""
    _INTERVAL[0], start = convention, len(_SEEN)
    try:
        build()
        return {(a, b): sign for a, b, sign in _SEEN[start:]}
    finally:
        _INTERVAL[0] = interval
        del _SEEN[start:]


FAILED_FR = 50.0  # a trained row fails when FR >= this in every seed at the nominal condition


def training_failed(row: dict) -> bool:
    """A trained (RL) row whose every seed ends early in at least FAILED_FR% of the
    nominal episodes: a training that failed (e.g. learned to drop the ball), not a
    controller to judge. It is marked in the tables and carries no verdict."""
    fr = row.get("FR", {}).get("per_seed") or []
    return row.get("controller") == "rl" and bool(fr) and min(fr) >= FAILED_FR


def _failed_note(rows) -> list[str]:
    names = [results.label(r) for r in rows if training_failed(r)]
    if not names:
        return []
    return [f"Training failed (FR >= {FAILED_FR:g}% in every seed, nominal condition; left out "
            f"of every verdict): {', '.join(names)}.", ""]


def _cap(c) -> str:
    return VelocityCap.parse(c).label


def _rl_rows(doc: Optional[dict], obs: str, v_max, actor: str) -> list[dict]:
    """RPO's RL rows by actor inputs, cap and actor ("mlp" for rows written before the key)."""
    return [r for r in (doc or {}).get("rows", [])
            if r["controller"] == "rl" and r["obs"] == obs and r["v_max"] == v_max
            and r.get("actor", "mlp") == actor and "trainer" not in r]


def _rl(doc: Optional[dict], obs: str, v_max, actor: str) -> Optional[dict]:
    rows = _rl_rows(doc, obs, v_max, actor)
    return rows[0] if rows else None


def best(rows) -> Optional[dict]:
    """The best row whose training did not fail: the one the most others are worse than
    (:func:`compare`), ties by SR, then by CONT."""
    live = [r for r in rows if r and not training_failed(r)]
    if not live:
        return None
    score = lambda r: (sum(compare(r, o)[0] for o in live if o is not r),
                       r["SR"]["mean"], -r["CONT_s"]["mean"])
    return max(live, key=score)


def per_cap_verdict(claim: str, label: str, pairs: dict, what: str,
                    skipped: Optional[dict] = None) -> str:
    """One hypothesis judged cap by cap: ``pairs`` maps cap -> (row a, row b), and the
    claim holds at a cap when a beats b there. Supported (every judged cap), not supported
    (none) or mixed (listed per cap); ``skipped`` {cap: why} are caps with no verdict (a
    failed training, every controller failing), named and left out."""
    skipped = skipped or {}
    res = {c: compare(a, b) for c, (a, b) in pairs.items()}
    wins = [c for c in res if res[c][0] > 0]
    verdict = ("has no verdict" if not res  # every cap skipped: nothing was judged
               else "is supported" if len(wins) == len(res)
               else "is not supported" if not wins
               else "is mixed (holds at " + ", ".join(_cap(c) for c in wins) + "; not at "
               + ", ".join(_cap(c) for c in res if c not in wins) + ")")
    parts = [f"{_cap(c)}: {_STEP[res[c][0]]} ({results.label(pairs[c][0])} vs "
             f"{results.label(pairs[c][1])}: {res[c][1]})" for c in res]
    parts += [f"{_cap(c)}: no verdict ({why})" for c, why in skipped.items()]
    return f"**{label}** ({claim}) {verdict}. Per cap, {what}: {'; '.join(parts)}."


def _mean_gains(row: dict) -> dict:
    """A row's learned gains over seeds: the geometric mean of Kp, Ti, Td (they live on a
    log scale), the arithmetic mean of a bias."""
    g = row["learned_pid"]
    return {k: float(np.mean(v)) if k == "bias" else float(np.exp(np.mean(np.log(np.abs(v)))))
            * (1.0 if k == "bias" or min(v) > 0 else -1.0) for k, v in g.items()}


def _gains_text(g: dict) -> str:
    text = f"Kp {g['kp']:.3g}, Ti {g['ti']:.3g} s, Td {g['td']:.3g} s"
    return text + (f", bias {g['bias']:.2g} m/s" if "bias" in g else "")


REACHED = float(np.log(2.0))  # within a factor of 2 of every searched gain: reached


def _log_gap(g: dict, ref: dict) -> float:
    """The largest |log| ratio over Kp, Ti, Td of two gain sets."""
    return max(abs(float(np.log(abs(g[k]) / ref[k]))) for k in ("kp", "ti", "td"))


def _reach(row: dict, searched: Optional[dict]) -> str:
    """Where an RL-PID row's optimiser went: its learned gains, and for a row that did not
    start at the searched gains whether it reached them (every gain within a factor of 2)."""
    g, start = _mean_gains(row), row.get("pid_start")
    text = f"{results.label(row)}: learned {_gains_text(g)}"
    if start:
        text += f" from {_gains_text(start)}"
    if searched and start and _log_gap(start, searched) > REACHED:
        gap0, gap1 = _log_gap(start, searched), _log_gap(g, searched)
        text += (f"; the largest log gap to the searched gains went from {gap0:.2f} to "
                 f"{gap1:.2f}, " + ("so it reached them" if gap1 <= REACHED else "so it did not "
                                    "reach them"))
    elif searched and start:
        text += f"; it moved from them by a largest log ratio of {_log_gap(g, start):.2f}"
    return text


def _h1(t1, t2) -> str:
    """H1: per cap, the better RL-PID row (the PID law tuned by RPO from the box centre or
    the searched gains) vs the searched PID."""
    pid = {c: _row(t1, "pid", "pid", c) for c in PID_CAPS}
    tuned = {c: _rl_rows(t2, "pid", c, "pid") for c in PID_CAPS}
    if not all(pid.values()) or not any(tuned.values()):
        return ("**H1** cannot be judged yet: it needs Table I's PID rows and Table II's RL-PID "
                "rows (`make ablation-gpu`).")
    pairs, skipped = {}, {}
    for c in PID_CAPS:
        if not tuned[c]:
            skipped[c] = "no RL-PID row"
        elif best(tuned[c]) is None:
            skipped[c] = "every RL-PID row's training failed"
        else:
            pairs[c] = (best(tuned[c]), pid[c])
    text = per_cap_verdict("RL finds better control parameters than PID tuning", "H1", pairs,
                           "the better RL-tuned PID vs the searched PID", skipped)
    text += (" Compared: RL-PID, the incremental PID law a = clip(Kp e' + Kp dt/Ti e + "
             "Kp Td/dt e'', ±a_max) whose three gains are log parameters, trained by RPO in "
             "Table II's program (curriculum, privileged critic, budget and seeds) from two "
             "starts, the PID search box's geometric centre and the searched gains, the better "
             "of the two per cap, vs the searched PID (Table I) at the same cap. ")
    reach = [_reach(r, pid[c].get("gains")) for c in PID_CAPS for r in tuned[c]
             if r.get("learned_pid")]
    text += ("Where the optimiser went (geometric mean over seeds): " + "; ".join(reach) + "."
             if reach else "")
    linear = [r for c in PID_CAPS for r in _rl_rows(t2, "pid", c, "linear") if r.get("learned_pid")]
    if linear:
        text += (" Not an H1 test, kept for comparison: the zero-initialised linear actor "
                 "clip(w·[e, e', e''] + b) from w = 0, b = 0, whose learned gains are "
                 + "; ".join(f"{_cap(r['v_max'])}: {_gains_text(_mean_gains(r))}" for r in linear)
                 + ".")
    return text


_H2_LINEAR = {"searched": "the searched PID (Table I; caps 0.1-0.5)", "pid": "the RL-PID rows",
              "linear": "the zero-initialised linear actor"}


def _h2(t1, t2) -> Optional[str]:
    """H2: per cap, the MLP on PID's inputs vs the best linear controller found by any
    method there (the searched PID, any RL-PID row, the zero-initialised linear actor);
    the closing sentence names the kinds of linear controller there were to compare."""
    pairs, skipped, kinds = {}, {}, set()
    for c in ABLATION_CAPS:
        mlp = _rl(t2, "pid", c, "mlp")
        found = {"searched": [_row(t1, "pid", "pid", c)] if c in PID_CAPS else [],
                 "pid": _rl_rows(t2, "pid", c, "pid"), "linear": _rl_rows(t2, "pid", c, "linear")}
        linear = [r for rows in found.values() for r in rows if r]
        if not mlp or not linear:
            continue
        kinds |= {k for k, rows in found.items() if any(rows)}
        lin = best(linear)
        if training_failed(mlp):
            skipped[c] = "the MLP's training failed"
        elif lin is None:
            skipped[c] = "every linear controller's training failed"
        elif max(mlp["SR"]["mean"], lin["SR"]["mean"]) < SR_MARGIN:
            skipped[c] = f"every controller fails: SR below {SR_MARGIN:g}%"
        else:
            pairs[c] = (mlp, lin)
    if not pairs and not skipped:
        return None
    named = [v for k, v in _H2_LINEAR.items() if k in kinds]
    same = (" (Table II, same RPO, critic, curriculum, budget and seeds as the MLP)"
            if kinds & {"pid", "linear"} else "")
    return (per_cap_verdict("a nonlinear map of the same inputs is the advantage", "H2", pairs,
                            "the MLP vs the best linear controller on the same inputs", skipped)
            + " Compared: the MLP actor on PID's inputs (Table II) vs, per cap, the best of the "
            f"linear controllers found by any method on the same inputs: {_and(named)}{same}.")


def _and(items: list) -> str:
    """'a', 'a and b', 'a, b and c'."""
    return items[0] if len(items) == 1 else ", ".join(items[:-1]) + " and " + items[-1]


def hypotheses(t1: Optional[dict], t2: Optional[dict], t3: Optional[dict] = None) -> list[str]:
    """One computed verdict per hypothesis, cap by cap (or why it cannot be judged yet).

    H1 (tuning): the better RL-PID row (the PID law with log gains tuned by RPO) vs the
    searched PID, per cap. H2 (nonlinear map): the MLP actor vs the best linear controller
    on the same inputs, per cap. H3 (information): Table III's identically trained `pid`
    subset vs the whole vector; Table II's comparison (the paper's setting) is reported beside
    it, with the difference in curriculum named. Rows whose training failed carry no
    verdict (:func:`training_failed`)."""
    h2 = _h2(t1, t2) or ("**H2** cannot be judged yet: it needs Table II's MLP rows and a "
                         "linear controller at the same caps (`make ablation-gpu`).")
    return [_h1(t1, t2), h2, _h3(t1, t2, t3)]


def _h3(t1, t2, t3) -> str:
    subsets = {r["obs"]: r for r in (t3 or {}).get("rows", []) if r["controller"] == "rl"}
    if "pid" not in subsets or "full" not in subsets:
        return ("**H3** cannot be judged yet: it needs Table III's `pid` and `full` observation "
                "subsets (`make obs-ablation-gpu`).")
    full, part = subsets["full"], subsets["pid"]
    failed = [results.label(r) for r in (full, part) if training_failed(r)]
    if failed:
        return (f"**H3** has no verdict: the training of {', '.join(failed)} failed "
                f"(FR >= {FAILED_FR:g}% in every seed).")
    sign, why = compare(full, part)
    verdict = {1: "supported", 0: "not supported (level)", -1: "not supported"}[sign]
    text = (f"**H3** (the richer observation is the advantage) is {verdict}: trained "
            f"identically ({_cap(full['v_max'])}, no curriculum, same budget and seeds), the "
            f"{FULL} is {_LEVEL[sign]} PID's inputs ({why})")
    rl_full = _rl(t1, "full", full["v_max"], "mlp")
    same = _rl(t2, "pid", full["v_max"], "mlp")
    if rl_full and same and not training_failed(rl_full) and not training_failed(same):
        s2, why2 = compare(rl_full, same)
        text += (f". In the paper's setting (Table I's full-observation row without a "
                 f"curriculum vs Table II's row on PID's inputs with one, so the two differ in "
                 f"curriculum too) the full observation is {_LEVEL[s2]} PID's inputs ({why2})")
    return text + "."


# The observation subsets in the order the ablation adds signals (ablation.OBS_SUBSETS).
SUBSET_ORDER = observation.ABLATION_ORDER
FULL = f"full {observation.SIZE}"  # how the sentences name the whole observation vector


def table3_findings(t1: Optional[dict], t3: Optional[dict]) -> list[str]:
    """Computed sentences for Table III: does a linear controller on the full state match
    full-obs RL (information vs nonlinearity), and which added signal closes the gap."""
    out = []
    rows3 = (t3 or {}).get("rows", [])
    rl_full = next((r for r in (t1 or {}).get("rows", []) if r["controller"] == "rl"
                    and r["obs"] == "full"), None)
    subsets = {r["obs"]: r for r in rows3 if r["controller"] == "rl"}
    rl_full = rl_full or subsets.get("full")  # Table I's row (the paper's budget) first
    lqr = next((r for r in rows3 if r["controller"] == "lqr" and rl_full
                and r["v_max"] == rl_full["v_max"]), None)
    if lqr and rl_full:
        sign, why = compare(lqr, rl_full)
        meaning = ("so the advantage is the information, not the nonlinearity of the policy"
                   if sign >= 0 else "so a nonlinear policy adds something beyond the information")
        out.append(f"**Linear full-state control**: {results.label(lqr)} is {_LEVEL[sign]} "
                   f"{results.label(rl_full)} ({why}), {meaning}.")
    else:
        out.append("**Linear full-state control** cannot be judged yet: the LQR row at the "
                   "full-obs RL cap or the full-obs RL row is missing.")
    have = [o for o in SUBSET_ORDER if o in subsets]
    if "full" in have and len(have) > 1:
        steps, into = [], {}  # into[b]: the sign of the step that adds b's signals
        for a, b in zip(have, have[1:]):
            into[b], why = compare(subsets[b], subsets[a])
            steps.append(f"{a} -> {b}: {_STEP[into[b]]} ({why})")
        gains = [f"`{a}` -> `{b}`" for a, b in zip(have, have[1:]) if into[b] > 0]
        first = next(o for o in have if compare(subsets[o], subsets["full"])[0] >= 0)
        text = (f"**Observation subsets**: the smallest actor input set that is level with "
                f"the {FULL} is `{first}`")
        if first == have[0]:
            text += ", so PID's inputs alone suffice at this cap and training"
        else:
            # Pairwise judgements with margins are not transitive: name the steps that are
            # clear gains, and say so when the step into `first` is itself within noise.
            prev = have[have.index(first) - 1]
            into_first = into[first]
            text += ("; the clear gain(s): " + ", ".join(gains)) if gains else \
                "; no single step is a clear gain (the gap closes within noise step by step)"
            if into_first == 0:
                text += (f"; the step `{prev}` -> `{first}` is itself level, so `{prev}` "
                         f"misses the {FULL} by a margin within noise of that step")
            elif into_first < 0:
                text += (f"; the step `{prev}` -> `{first}` is itself worse, so these "
                         f"levels are within noise of each other, not ordered")
        out.append(text + ". Step by step: " + "; ".join(steps) + ".")
    else:
        out.append("**Observation subsets** cannot be judged yet: the RL subset rows are missing.")
    return out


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


NOMINAL = ("nominal", "noise x0")  # the conditions of Tables IV and V a training is judged at


def _by_label(key: results.RowKey) -> str:
    return key.label


def failed_keys(doc: dict) -> set:
    """The controllers (row keys) of a condition grid (Tables IV, V) whose training failed,
    judged at the nominal condition (:func:`training_failed`): marked, and in no verdict."""
    return {results.row_key(r) for r in doc.get("rows", [])
            if r.get("condition") in NOMINAL and training_failed(r)}


def table4_md(t4: dict) -> str:
    keys, conds, cell = results.grid(t4["rows"])
    failed = failed_keys(t4)
    shown = lambda k: k.label + (" (training failed)" if k in failed else "")
    lines = ["| condition | " + " | ".join(f"{shown(k)}: SR % / CONT s" for k in keys) + " |",
             "|---|" + "---|" * len(keys)]
    for c in conds:
        vals = [(f"{cell[(k, c)]['SR']['mean']:.1f} / {cell[(k, c)]['CONT_s']['mean']:.2f}"
                 if (k, c) in cell else "–") for k in keys]
        lines.append(f"| {c} | " + " | ".join(vals) + " |")
    return "\n".join(lines)


def table4_findings(t4: Optional[dict]) -> list[str]:
    """Computed sentences for Table IV: each controller's mean and worst SR over the
    conditions, and each pair of controllers compared condition by condition with
    :func:`compare` (SR first, then CONT, with the hypotheses' margins)."""
    if not t4 or not t4.get("rows"):
        return ["**Robustness** cannot be judged yet: table4.json is missing."]
    keys, conds, cell = results.grid(t4["rows"])
    failed = failed_keys(t4)
    keys = [k for k in keys if k not in failed]
    out = [f"**{k.label}**: training failed, no verdict." for k in sorted(failed, key=_by_label)]
    for k in keys:
        srs = {c: cell[(k, c)]["SR"]["mean"] for c in conds if (k, c) in cell}
        worst = min(srs, key=srs.get)
        out.append(f"**{k.label}**: mean SR {sum(srs.values()) / len(srs):.1f}% over {len(srs)} "
                   f"conditions; worst: {worst} ({srs[worst]:.1f}%).")
    for i, ka in enumerate(keys):
        for kb in keys[i + 1:]:
            both = [c for c in conds if (ka, c) in cell and (kb, c) in cell]
            signs = [compare(cell[(ka, c)], cell[(kb, c)])[0] for c in both]
            worse = [c for c, sg in zip(both, signs) if sg < 0]
            out.append(f"**{ka.label} vs {kb.label}**: better in {signs.count(1)}, level in "
                       f"{signs.count(0)}, worse in {signs.count(-1)} of {len(both)} conditions"
                       + (f" (worse: {', '.join(worse)})" if worse else "") + ".")
    return out


GOAL_SR, GOAL_CONT = 95.0, 2.0  # Table V's goal: at noise x1, SR >= 95% with CONT <= 2 s


def table5_findings(t5: dict) -> list[str]:
    """Per condition the best controller (SR, then CONT), the noise-x1 goal, and the H3
    question under noise (full-observation RL vs RL on PID's inputs, both noise-trained)."""
    keys, conds, cell = results.grid(t5["rows"])
    failed = failed_keys(t5)
    keys = [k for k in keys if k not in failed]
    out = [f"**{k.label}**: its training failed (FR >= {FAILED_FR:g}% in every seed at noise x0): "
           "marked, and left out of every finding below." for k in sorted(failed, key=_by_label)]
    for c in conds:
        here = [cell[(k, c)] for k in keys if (k, c) in cell]
        best = max(here, key=lambda r: (r["SR"]["mean"], -r["CONT_s"]["mean"]))
        out.append(f"**{c}**: best {results.label(best)} (SR {best['SR']['mean']:.1f}%, "
                   f"CONT {best['CONT_s']['mean']:.2f} s).")
    x1 = [cell[(k, c)] for k in keys for c in conds if (k, c) in cell
          and cell[(k, c)].get("noise") == 1.0 and not cell[(k, c)].get("delay")]
    met = [results.label(r) for r in x1
           if r["SR"]["mean"] >= GOAL_SR and r["CONT_s"]["mean"] <= GOAL_CONT]
    out.append(f"**Goal at noise x1** (SR >= {GOAL_SR:g}% with CONT <= {GOAL_CONT:g} s): "
               + (f"met by {', '.join(met)}." if met else "met by none; closest: " + ", ".join(
                   f"{results.label(r)} (SR {r['SR']['mean']:.1f}%, CONT "
                   f"{r['CONT_s']['mean']:.2f} s)" for r in sorted(
                       x1, key=lambda r: -r["SR"]["mean"])[:3]) + "."))
    return out + noise_trained_findings(t5)


def _noise_rl(t5: dict, obs: str, memory: int, condition: str) -> Optional[dict]:
    """The noise-trained RL row of an actor observation and memory under a condition."""
    for r in t5["rows"]:
        if (r.get("controller") == "rl" and r.get("noise_trained") and r["obs"] == obs
                and r.get("memory", 0) == memory and r["condition"] == condition):
            return r
    return None


def noise_trained_findings(t5: dict) -> list[str]:
    """H3 under noise (full observation vs PID's inputs, both noise-trained, same program
    and seeds) and memory (the last frames vs the current observation), per condition. A
    pair with a failed training (:func:`failed_keys`) has no verdict, and says so."""
    rows = [r for r in t5["rows"] if r.get("controller") == "rl" and r.get("noise_trained")]
    if not rows:
        return ["**Rich observations under noise** (full-observation RL vs RL on PID's inputs, "
                "both trained with noise) cannot be judged yet: the noise-trained RL rows are "
                "not in table5.json."]
    failed = failed_keys(t5)
    memory = max(r.get("memory", 0) for r in rows)
    conds = list(dict.fromkeys(r["condition"] for r in rows))

    def judged(a, b) -> Optional[str]:
        if not (a and b):
            return None
        dead = [results.label(r) for r in (a, b) if results.row_key(r) in failed]
        if dead:
            return f"no verdict ({' and '.join(dead)}: training failed)"
        v, why = compare(a, b)
        return f"{_STEP[v]} ({why})"

    h3, mem = [], []
    for c in conds:
        got = judged(_noise_rl(t5, "full", 0, c), _noise_rl(t5, "pid", 0, c))
        h3 += [f"{c}: {got}"] if got else []
        for obs in ("full", "pid"):
            got = memory and judged(_noise_rl(t5, obs, memory, c), _noise_rl(t5, obs, 0, c))
            mem += [f"{obs} obs, {c}: {got}"] if got else []
    out = []
    if h3:
        out.append("**Rich observations under noise (H3)**: trained identically through the "
                   "noisy sensors on randomised plants (same program, budget and seeds), the "
                   "full observation vs PID's inputs: " + "; ".join(h3) + ".")
    if mem:
        out.append(f"**Memory** (the last {memory} observations vs the current one, both "
                   "noise-trained, same program and seeds): " + "; ".join(mem) + ".")
    return out


def noise_diagnosis_findings(doc: Optional[dict]) -> list[str]:
    """Why Table V's baselines on PID's information failed, from noise_diagnosis.json:
    whether dropping the ball paid (the noise-trained RL's discounted return against the
    filtered PID's, without and with the step-cost cap), and what the filter costs."""
    if not doc:
        return []
    out = []
    for noise in sorted({r["noise"] for r in doc["returns"]}):
        rl, fpid = (next(r for r in doc["returns"] if r["noise"] == noise and r["controller"].startswith(k))
                    for k in ("RL", "PID filtered"))
        paid = rl["return_without_cap"] > fpid["return_without_cap"]
        out.append(
            f"**Did dropping the ball pay (noise x{noise:g})?** "
            + ("Yes" if paid else "No") + f": without the step-cost cap, {rl['controller']} "
            f"(FR {rl['FR']:.1f}%) returned {rl['return_without_cap']:.1f} (discounted) against "
            f"{fpid['return_without_cap']:.1f} for the filtered PID on the same information "
            f"(FR {fpid['FR']:.1f}%); with the cap {rl['return_with_cap']:.1f} and "
            f"{fpid['return_with_cap']:.1f}. " + (
                "The early-termination exploit explains the collapse." if paid else
                "So the early-termination exploit is not what happened: keeping the ball paid "
                "better, and the collapse is a training that failed to find it."))
    lag = {(r["gains"], r["filter"], r["noise"]): r for r in doc["filter_lag"]}
    if lag:
        cap = doc["filter_lag"][0]["v_max"]
        g = lambda gains, filt, noise: lag[(gains, filt, noise)]
        out.append(
            f"**The filtered PID at noise x0 (v_max {cap:g})**: its gains reach SR "
            f"{g('filtered design', False, 0.0)['SR']:.1f}% without the filter and "
            f"{g('filtered design', True, 0.0)['SR']:.1f}% with it; the searched PID's gains "
            f"{g('searched PID', False, 0.0)['SR']:.1f}% and {g('searched PID', True, 0.0)['SR']:.1f}%. "
            f"At noise x1 both fail without the filter (FR {g('searched PID', False, 1.0)['FR']:.1f}% "
            f"and {g('filtered design', False, 1.0)['FR']:.1f}%). The filter's lag is what costs "
            "the PID at x0: on e alone the loop is at best a limit cycle, and a filter strong "
            "enough for noise x1 delays the derivative it steers by.")
    return out


def sim2sim_findings(doc: Optional[dict]) -> list[str]:
    """One computed sentence per controller: MJX vs MuJoCo's C engine on the same episodes."""
    if not doc or not doc.get("rows"):
        return []
    t = doc["targets"]
    out = []
    for r in doc["rows"]:
        d = r["diff_c_minus_mjx"]
        dsr, dcont = (d[k]["mean"] if isinstance(d[k], dict) else d[k] for k in ("SR", "CONT_s"))
        out.append(f"**{results.label(r)}**: C engine minus MJX, SR {dsr:+.1f} points, CONT "
                   f"{dcont:+.3f} s ({'within' if r['met']['all'] else 'outside'} the targets "
                   f"{t['SR_points']:g} points / {t['CONT_s']:g} s).")
    return out


def _prov_line(doc: dict) -> str:
    p = doc.get("provenance", {})
    commit = str(p.get("git_commit", "?"))
    commit = commit[:12] + ("+dirty" if commit.endswith("+dirty") else "")
    return (f"_{p.get('command', '?')} at {commit} on {p.get('device', '?')}, "
            f"jax {p.get('jax', '?')}, mujoco {p.get('mujoco', '?')}, {p.get('created', '?')}_")


def build(results_dir: Path = results.RESULTS_DIR) -> str:
    t1 = _load(results_dir / "table1.json")
    t2 = _load(results_dir / "table2.json")
    parts = ["# Results report", "",
             "Generated by `make report` from the JSON files in this folder; do not edit by hand.",
             "Evaluation: 1000 episodes of 10 s from a fixed seed, p_g = 0.5 m; RL rows are "
             "mean ± sample std (ddof 1) over training seeds. Verdicts compare 95% intervals: "
             "over training seeds the Student-t interval of the mean; for a one-run row (PID, "
             "LQR) Wilson's interval of its SR over the 1000 episodes (a bootstrap over them "
             "for CONT) widened to its values on 3 further evaluation sets where recorded. A "
             "difference counts when the means differ by more than "
             f"{SR_MARGIN:g} SR points (or CONT by {100 * CONT_MARGIN:g}%) and the intervals do "
             "not overlap. A trained row whose every seed ends early in at least "
             f"{FAILED_FR:g}% of the nominal episodes is a failed training: marked, and in no "
             "verdict. FR is the early-termination rate (the paper's hidden column). Paper "
             "numbers: the paper's Tables I and II (Isaac Lab physics; ours is MuJoCo-MJX).",
             ""]
    if t1:
        made = {}
        for r in t1["rows"]:
            made.setdefault(_prov_line({"provenance": r.get("provenance", {})}), []).append(
                results.label(r))
        parts += ["## Table I: RL (full observation) vs PID", "", table_md(t1, PAPER_T1), ""]
        parts += [f"{', '.join(names)}: {line}" for line, names in made.items()] + [""]
        parts += [f"{results.label(r)}: {r['budget']} (stock Brax ppo.train does not run on the GPU's "
                  "jax; the error: docs/tools.md)." for r in t1["rows"] if r.get("budget")]
        parts += [""] if any(r.get("budget") for r in t1["rows"]) else []
    if t2:
        parts += ["## Table II: RL with PID-equivalent actor inputs (privileged critic, curriculum)",
                  "", table_md(t2, PAPER_T2), "", _prov_line(t2), ""]
    t3 = _load(results_dir / "table3.json")
    parts += ["## Hypotheses", ""] + [f"- {s}" for s in hypotheses(t1, t2, t3)] + [""]
    parts += interval_changes(t1, t2, t3)
    t4 = _load(results_dir / "table4.json")
    if t3 or t4:
        parts += ["## Beyond the paper", ""]
    if t3:
        parts += ["### Table III: LQR on the full observation and RL actor observation subsets",
                  "", table3_md(t3), "", _prov_line(t3), ""]
        parts += [f"- {s}" for s in table3_findings(t1, t3)] + [""]
    if t4:
        parts += ["### Table IV: robustness (SR % / CONT s per condition)", "",
                  "Goal switch: the controllers' error histories move with the goal (bumpless), "
                  "so e' and e'' do not spike at the switch. Plant changes are the model "
                  "compiled with the changed masses and lengths (derived constants included).",
                  "", table4_md(t4), "",
                  _prov_line(t4), ""]
        parts += [f"- {s}" for s in table4_findings(t4)] + [""]
    parts += _table5_part(results_dir)
    s2s = _load(results_dir / "sim2sim.json")
    if s2s:
        parts += [f"### Engine cross-check: MJX vs MuJoCo's C engine ({s2s['eval']['episodes']} "
                  "evaluation episodes each)", ""]
        parts += [f"- {s}" for s in sim2sim_findings(s2s)] + ["", _prov_line(s2s), ""]
    return "\n".join(parts)


def _table5_part(results_dir: Path) -> list[str]:
    """Table V, its findings, and the diagnosis of its baselines on PID's information."""
    t5 = _load(results_dir / "table5.json")
    if not (t5 and t5.get("rows")):
        return []
    parts = ["### Table V: sensing noise and latency (SR % / CONT s)", "",
             "Noise x1: 1 mm on e, 0.01 m/s on v_b, 5 mrad on theta, 0.05 rad/s on omega; "
             "e' and e'' from the noisy e; the same noise draws for every controller; SR "
             "on the true e.", "", table4_md(t5), "", _prov_line(t5), ""]
    parts += [f"- {s}" for s in table5_findings(t5)] + [""]
    doc = _load(results_dir / "noise_diagnosis.json")
    diagnosis = noise_diagnosis_findings(doc)
    if diagnosis:
        parts += ["Why the baselines on PID's information failed (`make noise-diagnosis`, "
                  "200 training-like episodes):", ""] + [f"- {s}" for s in diagnosis] + [
            "", _prov_line(doc), ""]
    return parts


def interval_changes(t1, t2, t3) -> list[str]:
    """The comparisons of the hypotheses and Table III whose verdict differs between the
    intervals used now (:func:`interval`) and the percentile bootstrap over seeds with
    one-run rows as points used before (:func:`old_interval`)."""
    build = lambda: (hypotheses(t1, t2, t3), table3_findings(t1, t3))
    new, old = verdicts_under(interval, build), verdicts_under(old_interval, build)
    changed = [f"{a.label} vs {b.label}: {_STEP[old[k]]} -> {_STEP[new[k]]}"
               for k, (a, b) in ((k, k) for k in new) if k in old and old[k] != new[k]]
    if not changed:
        return []
    return ["Verdicts that changed with the intervals (percentile bootstrap over seeds and "
            "one-run rows as points -> the intervals above): " + "; ".join(changed) + ".", ""]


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
    t5 = _load(Path(results_dir) / "table5.json")
    if t5 and t5.get("rows"):
        plots.noise_sr_of_table(t5, Path(results_dir) / "noise_sr.png")
    if readme is not None and Path(readme).is_file():
        old = Path(readme).read_text()
        if README_START in old and README_END in old:
            head, rest = old.split(README_START, 1)
            _, tail = rest.split(README_END, 1)
            body = text.split("\n", 3)[3]  # without the report's own title lines
            if "\n## Beyond the paper" in body:  # the README keeps the paper's part
                body = body.split("\n## Beyond the paper")[0] + "\n" + README_MORE
            body = re.sub(r"\n(#+) ", r"\n#\1 ", body)  # nested under the README's "Results"
            new = f"{head}{README_START}\n{body.strip()}\n{README_END}{tail}"
            results.atomic_write_bytes(Path(readme), new.encode())
    return path
