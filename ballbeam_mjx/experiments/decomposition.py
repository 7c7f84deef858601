"""The RL-PID gap taken apart: per cap, a ladder of measured rows from a
hand-tuned PID to RL on the full observation, each step one change, and the verdicts read
off its steps. Pure functions: tables in, a ladder of :class:`Step` per cap out; the report,
``make ablation``'s closing lines and the tests call them on whatever tables they hold.

The steps, per cap 0.1 / 0.3 / 0.5:

1. hand-tuned PID: the best of the 27-point hand grid (pid_search.HAND_GRID);
2. RL-tuned PID: RL-PID (the PID law, its log gains trained by RPO), the best of its starts;
3. the best PID any tuner finds: Table I's searched PID, unless another tuner's gains beat
   them beyond the intervals (:func:`best_pid`);
4. the best linear controller on PID's inputs: step 3, RL-PID and the zero-initialised
   linear actor, the best;
5. the MLP on PID's inputs (Table II);
6. the MLP on the full observation, trained in Table II's program (same curriculum, budget
   and seeds; ablation.TABLE2_FULL). Table III's identically trained pair, at one cap and
   without the curriculum, is hypotheses.h3's.

A step is measured (a row), missing (the make target that makes it named) or failed (a
training marked failed: shown, never judged). Verdicts: H1 = step 2 vs step 1 (the paper's
"RL's optimisation vs manual tuning") and vs step 3 (RL as a tuner); H2 = step 5 vs step 4;
H3 = step 6 vs step 5.
"""

from __future__ import annotations

from typing import NamedTuple, Optional

from .. import results
from ..constants import PID_CAPS
from .hypotheses import and_list, cap_label, row_of, rows_of

MEASURED, MISSING, FAILED = "measured", "missing", "training failed"
SUPPORTED, NOT_SUPPORTED, INCONCLUSIVE = "supported", "not supported", "inconclusive"
NOT_YET, NO_VERDICT = "cannot be judged yet", "no verdict"
HAND_TAG, CMAES_TAG, SEARCH = "hand-tuned", "CMA-ES", "gain search"
# Each step: (key, what it is, the make target that makes its row).
STEPS = (("hand", "hand-tuned PID", "make tune-pid-cmaes-gpu"),
         ("rl_pid", "RL-tuned PID (best of its starts)", "make ablation-gpu H=H1"),
         ("best_pid", "best PID any tuner finds", "make tune-pid-gpu, make tune-pid-cmaes-gpu"),
         ("linear", "best linear controller on PID's inputs", "make ablation-gpu H=H2"),
         ("mlp", "MLP on PID's inputs", "make ablation-gpu H=H2"),
         ("full", "MLP on the full observation, same program",
          "make ablation-gpu H=all"))
WHAT = {k: w for k, w, _ in STEPS}
TARGET = {k: t for k, _, t in STEPS}


class Step(NamedTuple):
    """One rung: ``row`` (None when missing), ``status`` MEASURED, MISSING or FAILED, and
    ``how`` (who made the row: tuner or trainer, budget, seeds)."""
    key: str
    row: Optional[dict]
    status: str
    how: str = ""

    @property
    def what(self) -> str:
        return WHAT[self.key]

    @property
    def target(self) -> str:
        return how_to_make(self.key)


def how_to_make(key: str) -> str:
    """The make target(s) that make a step's row, as code; or why none does yet."""
    t = TARGET[key]
    return ", ".join(f"`{x}`" for x in t.split(", ")) if t.startswith("make ") else t


class Judged(NamedTuple):
    """One verdict at one cap: ``outcome`` and the sentence part that says what and why."""
    cap: float
    outcome: str
    text: str


def _step(key: str, row: Optional[dict], how: str = "") -> Step:
    if row is None:
        return Step(key, None, MISSING)
    return Step(key, row, FAILED if results.training_failed(row) else MEASURED,
                how or trained_how(row))


def trained_how(row: dict) -> str:
    """How a row was made, from what it records: RPO's budget and seeds, or one run."""
    n = len(row["SR"]["per_seed"])
    steps = row.get("env_steps_per_seed")
    if row.get("controller") == "rl":
        return (f"RPO, {steps / 1e6:.1f}M env steps per seed" if steps else "RPO") + f", {n} seed(s)"
    return "one run"


def tuner_budgets(cma: Optional[dict]) -> dict:
    """{tuner: how it tuned} of the PID rows, from the CMA-ES file (which records the
    search's budget it matched) or, without it, the tuners' names alone."""
    if not cma:
        return {SEARCH: "the gain search (Table I)", CMAES_TAG: "CMA-ES",
                HAND_TAG: "the 27-point hand grid"}
    eps, search = cma.get("episodes"), cma.get("search_budget_per_cap")
    spent = min(r["candidate_episodes"] for runs in cma["results"].values() for r in runs.values())
    return {SEARCH: f"the gain search (Table I, {search:,} candidate-episodes per cap)",
            CMAES_TAG: f"CMA-ES over the log gains from {and_list(list(cma['starts']))}, "
                       f"{spent:,} candidate-episodes per start, {eps} training episodes",
            HAND_TAG: f"the 27-point hand grid on {eps} training episodes"}


def best_pid(committed: Optional[dict], others: dict) -> tuple[Optional[str], Optional[dict]]:
    """The rule for Table I's PID row at a cap: the committed (searched) row, unless another
    tuner's row beats it beyond the intervals (results.compare); among several that do, the
    best. ``others``: {tuner: row or None}. Returns (tuner, row: a committed row adopted
    from another tuner names it, ``tuner``); (None, None) if there is no row."""
    beat = [r for r in others.values() if r and (committed is None or results.compare(r, committed).sign > 0)]
    row = results.best(beat) if beat else committed
    if row is None:
        return None, None
    return next((t for t, r in others.items() if r is row), row.get("tuner") or SEARCH), row


def _pid_rows(cma: Optional[dict], tag: str, cap) -> Optional[dict]:
    return row_of(cma, "pid", "pid", cap, tag=tag) if cma else None


def ladder(t1: Optional[dict], t2: Optional[dict], cma: Optional[dict], cap) -> tuple:
    """The six steps at one cap (see the module's docstring)."""
    how = tuner_budgets(cma)
    hand = _pid_rows(cma, HAND_TAG, cap)
    tuner, pid_best = best_pid(row_of(t1, "pid", "pid", cap),
                               {CMAES_TAG: _pid_rows(cma, CMAES_TAG, cap), HAND_TAG: hand})
    rl_pid = rows_of(t2, "rl", "pid", cap, "pid", tag=None)
    linear = [r for r in [pid_best] + rl_pid + rows_of(t2, "rl", "pid", cap, "linear", tag=None) if r]
    lin = results.best(linear)
    lin_how = (how.get(tuner, "") if lin is pid_best else trained_how(lin)) if lin else ""
    return (_step("hand", hand, how[HAND_TAG]),
            _step("rl_pid", results.best(rl_pid) or (rl_pid[0] if rl_pid else None)),
            _step("best_pid", pid_best, how.get(tuner, "")),
            _step("linear", lin or (linear[0] if linear else None), lin_how),
            _step("mlp", row_of(t2, "rl", "pid", cap, "mlp")),
            _step("full", row_of(t2, "rl", "full", cap, "mlp")))


def decompose(t1: Optional[dict], t2: Optional[dict], cma: Optional[dict],
              caps=PID_CAPS) -> dict:
    """{cap: (Step, ...)} for every cap of ``caps``."""
    return {c: ladder(t1, t2, cma, c) for c in caps}


def _named(s: Step) -> str:
    return f"{results.label(s.row)} ({s.how})" if s.row else s.what


def judge_pair(cap, a: Step, b: Step) -> Judged:
    """Step a against step b at a cap: missing, failed, or compare's sign as an outcome."""
    if MISSING in (a.status, b.status):
        gone = [s for s in (a, b) if s.status == MISSING]
        return Judged(cap, NOT_YET, "cannot be judged yet ("
                      + "; ".join(f"{s.what} missing: {s.target}" for s in gone) + ")")
    if FAILED in (a.status, b.status):
        bad = [results.label(s.row) for s in (a, b) if s.status == FAILED]
        return Judged(cap, NO_VERDICT, "no verdict (the training of "
                      f"{and_list(bad)} failed)")
    c = results.compare(a.row, b.row)
    outcome = {1: SUPPORTED, -1: NOT_SUPPORTED, 0: INCONCLUSIVE}[c.sign]
    shown = {1: "better than", -1: "worse than", 0: "level with (within the intervals)"}[c.sign]
    return Judged(cap, outcome, f"{_named(a)} is {shown} {_named(b)}: {c.why}")


def overall(judged: list) -> str:
    """One outcome over caps: the judged caps' common outcome, else mixed."""
    outs = {j.outcome for j in judged if j.outcome not in (NOT_YET, NO_VERDICT)}
    if not outs:
        return NOT_YET if any(j.outcome == NOT_YET for j in judged) else NO_VERDICT
    return outs.pop() if len(outs) == 1 else "mixed"


# (hypothesis, comparison's name, step a, step b): each verdict is a over b, per cap.
VERDICTS = (("H1", "RL-tuned PID vs hand-tuned PID", "rl_pid", "hand"),
            ("H1", "RL-tuned PID vs the best PID any tuner finds (RL as a tuner)", "rl_pid", "best_pid"),
            ("H2", "MLP vs the best linear controller on PID's inputs", "mlp", "linear"),
            ("H3", "full observation vs PID's inputs, same program", "full", "mlp"))


def verdicts(ladders: dict) -> list[tuple[str, str, str, list]]:
    """[(hypothesis, comparison, outcome, [Judged per cap])] from :func:`decompose`'s value."""
    out = []
    for h, name, a, b in VERDICTS:
        judged = [judge_pair(c, dict((s.key, s) for s in steps)[a], dict((s.key, s) for s in steps)[b])
                  for c, steps in ladders.items()]
        out.append((h, name, overall(judged), judged))
    return out


def sentences(ladders: dict, only=("H1", "H2", "H3")) -> list[str]:
    """One sentence per verdict (of the hypotheses ``only``): outcome, then per cap what was
    compared and the numbers (caps with the same text, e.g. the same missing rows, named
    together)."""
    out = []
    for h, name, outcome, judged in (v for v in verdicts(ladders) if v[0] in only):
        same = {}
        for j in judged:
            same.setdefault(j.text, []).append(cap_label(j.cap))
        out.append(f"**{h}** ({name}): {outcome}. "
                   + "; ".join(f"{and_list(caps)}: {text}" for text, caps in same.items()) + ".")
    return out


def missing(ladders: dict) -> list[str]:
    """One line per missing step: at which caps, and the make target that makes it."""
    gone = {}
    for c, steps in ladders.items():
        for s in steps:
            if s.status == MISSING:
                gone.setdefault(s.key, []).append(cap_label(c))
    return [f"{WHAT[k]} at {and_list(caps)}: {how_to_make(k)}" for k, caps in gone.items()]


SPLIT_SR = (50.0, 90.0)  # a seed below the first (%) while the others reach the second


def split_seeds(ladders: dict) -> list[str]:
    """One sentence per measured step whose seeds split: some below SPLIT_SR[0] % while
    every other reaches SPLIT_SR[1] % (the step's wide interval is that split, not a
    spread), with each such seed's SR and FR, so a reader sees which seeds a verdict of
    "level" rests on."""
    low, high = SPLIT_SR
    out, seen = [], set()
    for steps in ladders.values():
        for s in steps:
            if s.status != MEASURED or results.label(s.row) in seen:
                continue
            seen.add(results.label(s.row))
            sr, fr = s.row["SR"]["per_seed"], s.row["FR"]["per_seed"]
            seeds = s.row.get("seeds") or list(range(len(sr)))
            bad = [i for i, v in enumerate(sr) if v < low]
            good = [v for i, v in enumerate(sr) if i not in bad]
            if not bad or not good or min(good) < high:
                continue
            what = ", ".join(f"seed {seeds[i]} SR {sr[i]:.1f}% (FR {fr[i]:.1f}%)" for i in bad)
            out.append(f"**{results.label(s.row)}** ({s.what}): its seeds split, {what}, the "
                       f"other {len(sr) - len(bad)} at SR {high:g}% or more.")
    return out
