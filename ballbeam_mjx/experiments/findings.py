"""The computed sentences beyond the hypotheses: Tables III-V, the noise diagnosis and the
engine cross-check. Pure functions of the result documents (rows in, sentences out), each
comparison through results.compare; rows are picked by key (results.row_key), never by
display name or row order, and a row whose training failed is in no verdict.
"""

from __future__ import annotations

from typing import Optional

from .. import observation, results
from .hypotheses import FULL, LEVEL, STEP, row_of

SUBSET_ORDER = observation.ABLATION_ORDER  # the order the ablation adds signals in
NOMINAL = ("nominal", "noise x0")  # the conditions of Tables IV and V a training is judged at
GOAL_SR, GOAL_CONT = 95.0, 2.0  # Table V's goal: at noise x1, SR >= 95% with CONT <= 2 s


def failed_keys(doc: dict) -> set:
    """The controllers (row keys) of a condition grid (Tables IV, V) whose training failed,
    judged at the nominal condition (results.training_failed): marked, and in no verdict."""
    return {results.row_key(r) for r in doc.get("rows", [])
            if r.get("condition") in NOMINAL and results.training_failed(r)}


def _by_label(key: results.RowKey) -> str:
    return key.label


# ---- Table I ---------------------------------------------------------------------------------
def trainers(t1: Optional[dict]) -> list[str]:
    """RPO against stock Brax PPO on the full observation: same networks (one factory),
    evaluation and cap; the sentence names the budgets, which the rows record."""
    stock = next((r for r in (t1 or {}).get("rows", []) if results.row_key(r).controller == "brax_ppo"), None)
    rpo = stock and row_of(t1, "rl", "full", stock["v_max"], "mlp")  # at the stock row's cap
    if not (rpo and stock) or any(results.training_failed(r) for r in (rpo, stock)):
        return []
    cmp = results.compare(rpo, stock)
    steps = lambda r: f"{(r.get('env_steps_per_seed') or 0) / 1e6:.1f}M env steps x {len(r['seeds'])} seed(s)"
    return [f"**RPO vs stock Brax PPO**: {cmp.a.label} is {LEVEL[cmp.sign]} {cmp.b.label} "
            f"({cmp.why}). Compared: the same actor and critic networks (rpo.network_factory), "
            f"evaluation and cap; RPO {steps(rpo)} with its perturbation, fresh random resets "
            f"and monitoring, stock `ppo.train` {steps(stock)} with Brax's defaults."]


# ---- Table III -------------------------------------------------------------------------------
def _rl_full(t1: Optional[dict], subsets: dict) -> Optional[dict]:
    """The full-observation RL row LQR is judged against: Table I's (key rl/full/cap/mlp,
    no tag: not the stock Brax PPO row), else Table III's own, never a failed one."""
    cap = subsets["full"]["v_max"] if "full" in subsets else None
    for row in (row_of(t1, "rl", "full", cap, "mlp") if cap is not None else None,
                subsets.get("full")):
        if row and not results.training_failed(row):
            return row
    return None


def _subset_rows(t3: Optional[dict]) -> dict:
    """Table III's RL rows by observation subset (rows whose training failed left out)."""
    return {results.row_key(r).obs: r for r in (t3 or {}).get("rows", [])
            if results.row_key(r).controller == "rl" and not results.training_failed(r)}


def linear_full_state(t1: Optional[dict], t3: Optional[dict]) -> str:
    """Does LQR on the full state match full-observation RL (information vs nonlinearity)?"""
    rl_full = _rl_full(t1, _subset_rows(t3))
    lqr = rl_full and row_of(t3, "lqr", "full", rl_full["v_max"])
    if not (lqr and rl_full):
        return ("**Linear full-state control** cannot be judged yet: the LQR row at the "
                "full-obs RL cap or the full-obs RL row is missing.")
    cmp = results.compare(lqr, rl_full)
    meaning = ("so the advantage is the information, not the nonlinearity of the policy"
               if cmp.sign >= 0 else "so a nonlinear policy adds something beyond the information")
    return (f"**Linear full-state control**: {cmp.a.label} is {LEVEL[cmp.sign]} {cmp.b.label} "
            f"({cmp.why}), {meaning}.")


def observation_subsets(t3: Optional[dict]) -> str:
    """Which added signal closes the gap to the full observation, step by step."""
    subsets = _subset_rows(t3)
    have = [o for o in SUBSET_ORDER if o in subsets]
    if "full" not in have or len(have) < 2:
        return "**Observation subsets** cannot be judged yet: the RL subset rows are missing."
    steps, into = [], {}  # into[b]: the sign of the step that adds b's signals
    for a, b in zip(have, have[1:]):
        cmp = results.compare(subsets[b], subsets[a])
        into[b] = cmp.sign
        steps.append(f"{a} -> {b}: {STEP[cmp.sign]} ({cmp.why})")
    gains = [f"`{a}` -> `{b}`" for a, b in zip(have, have[1:]) if into[b] > 0]
    first = next(o for o in have if results.compare(subsets[o], subsets["full"]).sign >= 0)
    text = f"**Observation subsets**: the smallest actor input set that is level with the {FULL} is `{first}`"
    if first == have[0]:
        text += ", so PID's inputs alone suffice at this cap and training"
    else:
        # Pairwise judgements with margins are not transitive: name the steps that are clear
        # gains, and say so when the step into `first` is itself within noise.
        prev = have[have.index(first) - 1]
        text += ("; the clear gain(s): " + ", ".join(gains)) if gains else \
            "; no single step is a clear gain (the gap closes within noise step by step)"
        if into[first] == 0:
            text += (f"; the step `{prev}` -> `{first}` is itself level, so `{prev}` misses "
                     f"the {FULL} by a margin within noise of that step")
        elif into[first] < 0:
            text += (f"; the step `{prev}` -> `{first}` is itself worse, so these levels are "
                     "within noise of each other, not ordered")
    return text + ". Step by step: " + "; ".join(steps) + "."


def table3(t1: Optional[dict], t3: Optional[dict]) -> list[str]:
    return [linear_full_state(t1, t3), observation_subsets(t3)]


# ---- Table IV --------------------------------------------------------------------------------
def table4(t4: Optional[dict]) -> list[str]:
    """Each controller's mean and worst SR over the conditions, and each pair compared
    condition by condition (SR first, then CONT, with the hypotheses' margins)."""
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
            signs = [results.compare(cell[(ka, c)], cell[(kb, c)]).sign for c in both]
            worse = [c for c, sg in zip(both, signs) if sg < 0]
            out.append(f"**{ka.label} vs {kb.label}**: better in {signs.count(1)}, level in "
                       f"{signs.count(0)}, worse in {signs.count(-1)} of {len(both)} conditions"
                       + (f" (worse: {', '.join(worse)})" if worse else "") + ".")
    return out


# ---- Table V ---------------------------------------------------------------------------------
def table5(t5: dict) -> list[str]:
    """Per condition the best controller (SR, then CONT), the noise-x1 goal, and the H3
    question under noise (full-observation RL vs RL on PID's inputs, both noise-trained)."""
    keys, conds, cell = results.grid(t5["rows"])
    failed = failed_keys(t5)
    keys = [k for k in keys if k not in failed]
    out = [f"**{k.label}**: its training failed (FR >= {results.FAILED_FR:g}% in every seed at "
           "noise x0): marked, and left out of every finding below."
           for k in sorted(failed, key=_by_label)]
    for c in conds:
        here = [cell[(k, c)] for k in keys if (k, c) in cell]
        top = max(here, key=lambda r: (r["SR"]["mean"], -r["CONT_s"]["mean"]))
        out.append(f"**{c}**: best {results.label(top)} (SR {top['SR']['mean']:.1f}%, "
                   f"CONT {top['CONT_s']['mean']:.2f} s).")
    x1 = [cell[(k, c)] for k in keys for c in conds if (k, c) in cell
          and cell[(k, c)].get("noise") == 1.0 and not cell[(k, c)].get("delay")]
    met = [results.label(r) for r in x1
           if r["SR"]["mean"] >= GOAL_SR and r["CONT_s"]["mean"] <= GOAL_CONT]
    out.append(f"**Goal at noise x1** (SR >= {GOAL_SR:g}% with CONT <= {GOAL_CONT:g} s): "
               + (f"met by {', '.join(met)}." if met else "met by none; closest: " + ", ".join(
                   f"{results.label(r)} (SR {r['SR']['mean']:.1f}%, CONT "
                   f"{r['CONT_s']['mean']:.2f} s)" for r in sorted(
                       x1, key=lambda r: -r["SR"]["mean"])[:3]) + "."))
    return out + noise_trained(t5)


def _noise_rl(t5: dict, obs: str, memory: int, condition: str) -> Optional[dict]:
    """The noise-trained RL row of an actor observation and memory under a condition."""
    for r in t5["rows"]:
        if (r.get("controller") == "rl" and r.get("noise_trained") and r["obs"] == obs
                and r.get("memory", 0) == memory and r["condition"] == condition):
            return r
    return None


def noise_trained(t5: dict) -> list[str]:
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
        cmp = results.compare(a, b)
        return f"{STEP[cmp.sign]} ({cmp.why})"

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


# ---- the noise diagnosis -----------------------------------------------------------------------
DROPS_FR = 50.0  # FR (%) above which a policy is one that mostly drops the ball


def dropping_paid(doc: dict) -> list[str]:
    """Per noise level: did the noise-trained RL's early termination return more than the
    filtered PID on the same information (discounted, without and with the step-cost cap)?
    Asked only of a policy that mostly drops the ball (FR > DROPS_FR); one that keeps it
    failed otherwise, and the sentence says so."""
    out = []
    for noise in sorted({r["noise"] for r in doc["returns"]}):
        rl, fpid = (next(r for r in doc["returns"] if r["noise"] == noise
                         and r["controller"].startswith(k)) for k in ("RL", "PID filtered"))
        returns = (f"without the step-cost cap, {rl['controller']} (FR {rl['FR']:.1f}%) returned "
                   f"{rl['return_without_cap']:.1f} (discounted) against "
                   f"{fpid['return_without_cap']:.1f} for the filtered PID on the same "
                   f"information (FR {fpid['FR']:.1f}%); with the cap {rl['return_with_cap']:.1f} "
                   f"and {fpid['return_with_cap']:.1f}.")
        head = f"**Did dropping the ball pay (noise x{noise:g})?** "
        if rl["FR"] <= DROPS_FR:
            out.append(head + f"The question does not arise: the policy keeps the ball in most "
                       f"episodes (FR at most {DROPS_FR:g}%), so early termination is not how "
                       "it fails; " + returns)
            continue
        paid = rl["return_without_cap"] > fpid["return_without_cap"]
        out.append(head + ("Yes" if paid else "No") + ": " + returns + " " + (
            "The early-termination exploit explains the collapse." if paid else
            "So the early-termination exploit is not what happened: keeping the ball paid "
            "better, and the collapse is a training that failed to find it."))
    return out


def filter_cost(doc: dict) -> list[str]:
    """What the filtered PID's filter costs at noise x0, for its own gains and the searched
    PID's: a conclusion only where the numbers carry it (both gain sets lose more than
    SR_MARGIN points with the filter at x0, so the filter, not the gains, is the cost)."""
    lag = {(r["gains"], r["filter"], r["noise"]): r for r in doc.get("filter_lag", [])}
    if not lag:
        return []
    cap = doc["filter_lag"][0]["v_max"]
    sr = lambda gains, filt, noise: lag[(gains, filt, noise)]["SR"]
    fr = lambda gains, filt, noise: lag[(gains, filt, noise)]["FR"]
    sets = ("filtered design", "searched PID")
    text = (f"**The filtered PID at noise x0 (v_max {cap:g})**: its gains reach SR "
            f"{sr(sets[0], False, 0.0):.1f}% without the filter and {sr(sets[0], True, 0.0):.1f}% "
            f"with it; the searched PID's gains {sr(sets[1], False, 0.0):.1f}% and "
            f"{sr(sets[1], True, 0.0):.1f}%. At noise x1 both fail without the filter (FR "
            f"{fr(sets[1], False, 1.0):.1f}% and {fr(sets[0], False, 1.0):.1f}%).")
    costs = [sr(g, False, 0.0) - sr(g, True, 0.0) for g in sets]
    if min(costs) > results.SR_MARGIN:
        text += (f" The filter alone costs {costs[0]:.1f} and {costs[1]:.1f} SR points at x0 "
                 "for the two gain sets, so its lag, not the gains, is what costs the PID there.")
    return [text]


def noise_diagnosis(doc: Optional[dict]) -> list[str]:
    """Why Table V's baselines on PID's information failed (noise_diagnosis.json)."""
    return dropping_paid(doc) + filter_cost(doc) if doc else []


# ---- the engine cross-check -------------------------------------------------------------------
def sim2sim(doc: Optional[dict]) -> list[str]:
    """One sentence per controller: MJX vs MuJoCo's C engine on the same episodes."""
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
