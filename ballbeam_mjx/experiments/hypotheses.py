"""H1-H3 as pure functions: result tables in, a :class:`Verdict` out.

Each verdict names the rows it compared (by row key), the comparison of each pair
(results.compare: means, 95% intervals, which metric decided), the caps it left out and
why, its outcome and the sentence the report prints. Nothing here reads files or keeps
state: the report (rendering), ``make ablation``'s closing lines and the tests call the
same functions on whatever tables they hold, committed or hand-made.

- H1 (tuning): per cap, the better RL-PID row (the PID law with log gains tuned by RPO)
  vs the searched PID.
- H2 (nonlinear map): per cap, the MLP actor vs the best linear controller on the same
  inputs (the searched PID, any RL-PID row, the zero-initialised linear actor).
- H3 (information): Table III's identically trained `pid` subset vs the full observation;
  Table II's comparison (the paper's setting) beside it, the difference in curriculum named.
Rows whose training failed carry no verdict (results.training_failed).
"""

from __future__ import annotations

from typing import NamedTuple, Optional

import numpy as np

from .. import observation, results
from ..cap import VelocityCap
from ..constants import ABLATION_CAPS, PID_CAPS

SUPPORTED, NOT_SUPPORTED, MIXED = "supported", "not supported", "mixed"
NO_VERDICT, NOT_YET = "no verdict", "cannot be judged yet"
FULL = f"full {observation.SIZE}"  # how the sentences name the whole observation vector
# How a comparison's sign reads in a sentence.
LEVEL = {1: "better than", 0: "level with", -1: "worse than"}
STEP = {1: "better", 0: "level", -1: "worse"}
REACHED = float(np.log(2.0))  # within a factor of 2 of every searched gain: reached
# RL-PID's starts (Table II's tags; ablation.py's variants carry them). A row "from the
# searched gains" must have started at Table I's current gains, or it tested other gains.
SEARCHED_START = "from the searched gains"
START_RTOL = 1e-5  # float32 round trips of a gain through the policy file


class Verdict(NamedTuple):
    """One hypothesis judged: ``compared`` holds (cap or setting, results.Comparison) per
    judged pair, ``skipped`` (cap, why) per cap left out, ``outcome`` one of SUPPORTED,
    NOT_SUPPORTED, MIXED, NO_VERDICT, NOT_YET, and ``sentence`` what the report prints."""
    hypothesis: str
    claim: str
    outcome: str
    compared: tuple
    skipped: tuple
    sentence: str


def cap_label(c) -> str:
    return VelocityCap.parse(c).label


def and_list(items: list) -> str:
    """'a', 'a and b', 'a, b and c'."""
    return items[0] if len(items) == 1 else ", ".join(items[:-1]) + " and " + items[-1]


# ---- selecting rows by key ------------------------------------------------------------------
def rows_of(doc: Optional[dict], controller: str, obs: str, cap, actor: str = "",
            tag: Optional[str] = "") -> list[dict]:
    """The rows of a table whose key is (controller, obs, cap, actor, tag); ``tag=None``:
    any tag (e.g. RL-PID's starts). Keys, never display names or row order."""
    want = results.RowKey.of(controller, obs, cap, actor)
    return [r for r in (doc or {}).get("rows", []) if "condition" not in r
            and results.row_key(r)._replace(tag="") == want
            and (tag is None or results.row_key(r).tag == tag)]


def row_of(doc: Optional[dict], controller: str, obs: str, cap, actor: str = "",
           tag: str = "") -> Optional[dict]:
    rows = rows_of(doc, controller, obs, cap, actor, tag)
    return rows[0] if rows else None


# ---- judging caps ---------------------------------------------------------------------------
def per_cap(hypothesis: str, claim: str, pairs: dict, what: str,
            skipped: Optional[dict] = None) -> Verdict:
    """A hypothesis judged cap by cap: ``pairs`` maps cap -> (row a, row b), and the claim
    holds at a cap when a beats b there. Supported (every judged cap), not supported
    (none) or mixed (listed per cap); ``skipped`` {cap: why} are caps with no verdict,
    named and left out."""
    skipped = skipped or {}
    res = {c: results.compare(a, b) for c, (a, b) in pairs.items()}
    wins = [c for c in res if res[c].sign > 0]
    outcome = (NO_VERDICT if not res else SUPPORTED if len(wins) == len(res)
               else NOT_SUPPORTED if not wins else MIXED)
    verdict = {NO_VERDICT: "has no verdict", SUPPORTED: "is supported",
               NOT_SUPPORTED: "is not supported"}.get(outcome) or (
        "is mixed (holds at " + ", ".join(cap_label(c) for c in wins) + "; not at "
        + ", ".join(cap_label(c) for c in res if c not in wins) + ")")
    parts = [f"{cap_label(c)}: {STEP[res[c].sign]} ({res[c].a.label} vs {res[c].b.label}: "
             f"{res[c].why})" for c in res]
    parts += [f"{cap_label(c)}: no verdict ({why})" for c, why in skipped.items()]
    sentence = f"**{hypothesis}** ({claim}) {verdict}. Per cap, {what}: {'; '.join(parts)}."
    return Verdict(hypothesis, claim, outcome, tuple(res.items()), tuple(skipped.items()),
                   sentence)


def not_yet(hypothesis: str, claim: str, sentence: str) -> Verdict:
    return Verdict(hypothesis, claim, NOT_YET, (), (), sentence)


# ---- H1: tuning -----------------------------------------------------------------------------
H1_CLAIM = "RL finds better control parameters than PID tuning"


def mean_gains(row: dict) -> dict:
    """A row's learned gains over seeds: the geometric mean of Kp, Ti, Td (they live on a
    log scale), the arithmetic mean of a bias."""
    g = row["learned_pid"]
    return {k: float(np.mean(v)) if k == "bias" else float(np.exp(np.mean(np.log(np.abs(v)))))
            * (1.0 if k == "bias" or min(v) > 0 else -1.0) for k, v in g.items()}


def gains_text(g: dict) -> str:
    text = f"Kp {g['kp']:.3g}, Ti {g['ti']:.3g} s, Td {g['td']:.3g} s"
    return text + (f", bias {g['bias']:.2g} m/s" if "bias" in g else "")


def log_gap(g: dict, ref: dict) -> float:
    """The largest |log| ratio over Kp, Ti, Td of two gain sets."""
    return max(abs(float(np.log(abs(g[k]) / ref[k]))) for k in ("kp", "ti", "td"))


def reach(row: dict, searched: Optional[dict]) -> str:
    """Where an RL-PID row's optimiser went: its learned gains, and for a row that did not
    start at the searched gains whether it reached them (every gain within a factor of 2)."""
    g, start = mean_gains(row), row.get("pid_start")
    text = f"{results.label(row)}: learned {gains_text(g)}"
    if start:
        text += f" from {gains_text(start)}"
    if searched and start and log_gap(start, searched) > REACHED:
        gap0, gap1 = log_gap(start, searched), log_gap(g, searched)
        text += (f"; the largest log gap to the searched gains went from {gap0:.2f} to "
                 f"{gap1:.2f}, " + ("so it reached them" if gap1 <= REACHED else "so it did not "
                                    "reach them"))
    elif searched and start:
        text += f"; it moved from them by a largest log ratio of {log_gap(g, start):.2f}"
    return text


def stale_start(row: dict, pid_row: Optional[dict]) -> Optional[str]:
    """Why an RL-PID row "from the searched gains" did not start at Table I's current gains
    (the gains were searched again since), or None."""
    start, gains = row.get("pid_start"), (pid_row or {}).get("gains")
    if results.row_key(row).tag != SEARCHED_START or not (start and gains):
        return None
    if all(abs(start[k] - gains[k]) <= START_RTOL * abs(gains[k]) for k in ("kp", "ti", "td")):
        return None
    return (f"{results.label(row)} started at {gains_text(start)}, Table I's gains are "
            f"{gains_text(gains)}")


def _law_text(rows: list) -> str:
    laws = sorted({r["pid_law"] for r in rows if r.get("pid_law")})
    return ("the incremental PID law " + " / ".join(laws)) if laws else (
        "the incremental PID law a = clip(Kp e' + Kp dt/Ti e + Kp Td/dt e'', ±a_max)")


def _starts_text(rows: list) -> str:
    tags = list(dict.fromkeys(results.row_key(r).tag for r in rows if results.row_key(r).tag))
    return f"from {len(tags)} start(s) ({'; '.join(tags)})" if tags else "from its start"


def _saturation(rows: list) -> str:
    shares = [(results.label(r), float(np.mean(r["saturated_share"]))) for r in rows
              if r.get("saturated_share")]
    return ("; ".join(f"{n}: {100 * s:.0f}%" for n, s in shares)) if shares else ""


def h1(t1: Optional[dict], t2: Optional[dict]) -> Verdict:
    """Per cap, the better RL-PID row (the PID law tuned by RPO, from each start it was
    given) vs the searched PID of Table I. A row that claims the searched gains as its
    start but started elsewhere (:func:`stale_start`) is left out and named."""
    pid = {c: row_of(t1, "pid", "pid", c) for c in PID_CAPS}
    tuned = {c: rows_of(t2, "rl", "pid", c, "pid", tag=None) for c in PID_CAPS}
    stale = [why for c in PID_CAPS for r in tuned[c] if (why := stale_start(r, pid[c]))]
    tuned = {c: [r for r in rows if not stale_start(r, pid[c])] for c, rows in tuned.items()}
    if not all(pid.values()) or not any(tuned.values()):
        return not_yet("H1", H1_CLAIM, "**H1** cannot be judged yet: it needs Table I's PID "
                       "rows and Table II's RL-PID rows (`make ablation-gpu`).")
    pairs, skipped = {}, {}
    for c in PID_CAPS:
        if not tuned[c]:
            skipped[c] = "no RL-PID row"
        elif results.best(tuned[c]) is None:
            skipped[c] = "every RL-PID row's training failed"
        else:
            pairs[c] = (results.best(tuned[c]), pid[c])
    v = per_cap("H1", H1_CLAIM, pairs, "the better RL-tuned PID vs the searched PID", skipped)
    rows = [r for c in PID_CAPS for r in tuned[c]]
    text = v.sentence + (
        f" Compared: RL-PID, {_law_text(rows)} whose three gains are log parameters, trained "
        "by RPO in Table II's program (curriculum, privileged critic, budget and seeds) "
        f"{_starts_text(rows)}, the best per cap, vs the searched PID (Table I) at the same "
        "cap. ")
    if stale:
        text += "Left out, a start that is not Table I's current gains: " + "; ".join(stale) + ". "
    saturated = _saturation(rows)
    if saturated:
        text += f"Share of evaluation steps at |a| >= 0.9999 a_max: {saturated}. "
    where = [reach(r, pid[c].get("gains")) for c in PID_CAPS for r in tuned[c]
             if r.get("learned_pid")]
    text += ("Where the optimiser went (geometric mean over seeds): " + "; ".join(where) + "."
             if where else "")
    linear = [r for c in PID_CAPS for r in rows_of(t2, "rl", "pid", c, "linear", tag=None)
              if r.get("learned_pid")]
    if linear:
        text += (" Not an H1 test, kept for comparison: the zero-initialised linear actor "
                 "clip(w·[e, e', e''] + b) from w = 0, b = 0, whose learned gains are "
                 + "; ".join(f"{cap_label(r['v_max'])}: {gains_text(mean_gains(r))}"
                             for r in linear) + ".")
    return v._replace(sentence=text)


# ---- H2: a nonlinear map ----------------------------------------------------------------------
H2_CLAIM = "a nonlinear map of the same inputs is the advantage"
H2_LINEAR = {"searched": "the searched PID (Table I; caps 0.1-0.5)", "pid": "the RL-PID rows",
             "linear": "the zero-initialised linear actor"}


def h2(t1: Optional[dict], t2: Optional[dict]) -> Verdict:
    """Per cap, the MLP on PID's inputs vs the best linear controller found by any method
    there; the closing sentence names the kinds of linear controller there were to compare."""
    pairs, skipped, kinds = {}, {}, set()
    for c in ABLATION_CAPS:
        mlp = row_of(t2, "rl", "pid", c, "mlp")
        found = {"searched": [row_of(t1, "pid", "pid", c)] if c in PID_CAPS else [],
                 "pid": rows_of(t2, "rl", "pid", c, "pid", tag=None),
                 "linear": rows_of(t2, "rl", "pid", c, "linear", tag=None)}
        linear = [r for rows in found.values() for r in rows if r]
        if not mlp or not linear:
            continue
        kinds |= {k for k, rows in found.items() if any(rows)}
        lin = results.best(linear)
        if results.training_failed(mlp):
            skipped[c] = "the MLP's training failed"
        elif lin is None:
            skipped[c] = "every linear controller's training failed"
        elif max(mlp["SR"]["mean"], lin["SR"]["mean"]) < results.SR_MARGIN:
            skipped[c] = f"every controller fails: SR below {results.SR_MARGIN:g}%"
        else:
            pairs[c] = (mlp, lin)
    if not pairs and not skipped:
        return not_yet("H2", H2_CLAIM, "**H2** cannot be judged yet: it needs Table II's MLP "
                       "rows and a linear controller at the same caps (`make ablation-gpu`).")
    named = [v for k, v in H2_LINEAR.items() if k in kinds]
    same = (" (Table II, same RPO, critic, curriculum, budget and seeds as the MLP)"
            if kinds & {"pid", "linear"} else "")
    v = per_cap("H2", H2_CLAIM, pairs, "the MLP vs the best linear controller on the same "
                "inputs", skipped)
    return v._replace(sentence=v.sentence + " Compared: the MLP actor on PID's inputs (Table "
                      "II) vs, per cap, the best of the linear controllers found by any method "
                      f"on the same inputs: {and_list(named)}{same}.")


# ---- H3: information ------------------------------------------------------------------------
H3_CLAIM = "the richer observation is the advantage"


def h3(t1: Optional[dict], t2: Optional[dict], t3: Optional[dict]) -> Verdict:
    """Table III's `pid` subset vs its `full` row (same program, budget and seeds); then
    the paper's setting (Table I's full-observation row vs Table II's on PID's inputs)."""
    subsets = {results.row_key(r).obs: r for r in (t3 or {}).get("rows", [])
               if results.row_key(r).controller == "rl"}
    full, part = subsets.get("full"), subsets.get("pid")
    if not (full and part):
        return not_yet("H3", H3_CLAIM, "**H3** cannot be judged yet: it needs Table III's "
                       "`pid` and `full` observation subsets (`make obs-ablation-gpu`).")
    failed = [results.label(r) for r in (full, part) if results.training_failed(r)]
    if failed:
        return Verdict("H3", H3_CLAIM, NO_VERDICT, (), (), (
            f"**H3** has no verdict: the training of {', '.join(failed)} failed "
            f"(FR >= {results.FAILED_FR:g}% in every seed)."))
    cmp = results.compare(full, part)
    outcome = SUPPORTED if cmp.sign > 0 else NOT_SUPPORTED
    shown = {1: "supported", 0: "not supported (level)", -1: "not supported"}[cmp.sign]
    text = (f"**H3** ({H3_CLAIM}) is {shown}: trained identically ({cap_label(full['v_max'])}, "
            f"no curriculum, same budget and seeds), the {FULL} is {LEVEL[cmp.sign]} PID's "
            f"inputs ({cmp.why})")
    compared = [(full["v_max"], cmp)]
    rl_full = row_of(t1, "rl", "full", full["v_max"], "mlp")
    same = row_of(t2, "rl", "pid", full["v_max"], "mlp")
    if rl_full and same and not results.training_failed(rl_full) \
            and not results.training_failed(same):
        paper = results.compare(rl_full, same)
        text += (f". In the paper's setting (Table I's full-observation row without a "
                 f"curriculum vs Table II's row on PID's inputs with one, so the two differ in "
                 f"curriculum too) the full observation is {LEVEL[paper.sign]} PID's inputs "
                 f"({paper.why})")
        compared.append(("paper's setting", paper))
    return Verdict("H3", H3_CLAIM, outcome, tuple(compared), (), text + ".")


def judge(t1: Optional[dict], t2: Optional[dict], t3: Optional[dict] = None) -> dict:
    """{"H1": Verdict, "H2": Verdict, "H3": Verdict} from Tables I-III (any may be None)."""
    return {"H1": h1(t1, t2), "H2": h2(t1, t2), "H3": h3(t1, t2, t3)}


def sentences(t1: Optional[dict], t2: Optional[dict], t3: Optional[dict] = None) -> list[str]:
    return [v.sentence for v in judge(t1, t2, t3).values()]
