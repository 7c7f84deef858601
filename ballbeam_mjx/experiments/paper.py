"""``make paper-gpu`` / ``make paper``: every result of the paper in one command, in phases.

Why phases: each result comes from its own command (``tune-pid``, ``lqr``, ``train`` ...),
some need the results of others (LQR identifies with the searched PID gains; robustness
and sensing evaluate the trained policy and both gains). PHASES lists them once, in that
dependency order, for the GPU and for the CPU. Each phase runs as a child process of the
same CLI its single make target uses: its GPU memory is freed when it ends, a failure is
its exit status, and its result files record ``BALLBEAM_COMMAND`` = "make paper-gpu (phase
NAME)" and the commit this command read at its start (``BALLBEAM_GIT_COMMIT``).

One command table: each phase names that make target (``Phase.target``, a line of the
Makefile's command table) beside its command line, and tests/test_paper.py holds the two
equal (what ``make -n TARGET`` prints), so a command changed in one place fails the tests.

The skip rule, so that a run cut off by the GPU machine's 10-minute limit finishes in a
second call: at a clean commit C, a phase is skipped when

1. every result file it writes carries C in the provenance the phase itself wrote, with the
   command of this phase ("... (phase NAME)"): the file's provenance for a file it writes
   alone (gains, sim2sim.json), each of its rows' provenance for a table it shares with
   other phases (results.write_table keeps the other rows and their provenance, while the
   file's provenance is that of its last writer), and the file's and every row's for a table
   it owns (table4.json, table5.json; copied rows with a ``source`` keep their source's);
2. and this device's record (paper_<device>.json at C) shows it ran, in a call no earlier
   than the last run of each phase it depends on (``after``): a rerun of tune-pid makes lqr,
   robustness and sensing run again. A phase without result files (eval, report) has rule 2
   only.

A dirty tree or an unknown commit skips nothing. C is the commit of the code: the newest
commit that changed anything but the outputs (experiments/results, experiments/configs,
experiments/logs, README.md) and the paths no phase runs (tests, docs, .ci), "+dirty" only
when tracked files other than those differ from HEAD: neither the results a call writes nor
their commit, nor a fix to a test, changes C for the next call.
The record (per phase: status ran / skipped / failed, wall seconds of every attempt) is
written atomically after every phase and merged over the calls at the same commit.

Side by side (``--jobs N``): a phase starts as soon as the phases it reads have ended in
this call, up to N at once on the one card. Each is its own process, as alone, so the
results are the same; what changes is when it runs. The tables they share are merged
under their folder's lock (results.write_table) and each training holds its own run
directory (runlock), so phases side by side lose none of each other's rows or checkpoints.
"""

from __future__ import annotations

import contextlib
import copy
import dataclasses
import datetime
import json
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Callable, Optional, Sequence, Union

from .. import paths, results
from ..config import REPO_ROOT, ConfigError, shown
from ..constants import PID_CAPS, RL_V_MAX

CONFIG_DIR = paths.CONFIGS_DIR
# Tracked paths the phases write: their changes do not make the code's commit dirty.
OUTPUT_PATHS = ("experiments/results", "experiments/configs", "experiments/logs", "README.md")
# Tracked paths no phase runs or reads (the tests, the docs, CI's script): a commit that
# changes only these and the outputs keeps the code's commit, so calls over it continue.
NOT_CODE = OUTPUT_PATHS + ("tests", "docs", ".ci")
ALL_ROWS = "all"
RowSpec = Union[None, str, Callable[[], Sequence[Union[str, "results.RowKey"]]]]


@dataclasses.dataclass(frozen=True)
class Output:
    """A result file a phase writes. ``rows``: None, the file is the phase's alone (its
    provenance is checked); ALL_ROWS, a table the phase owns (the file's and every own
    row's); a function giving the phase's rows in a shared table by key (results.RowKey,
    matched by results.row_key; or by name) (lazy: they come from modules that import JAX).
    ``also_by``: phases that may rewrite some of those rows at the same commit (CMA-ES's
    gains adopted into Table I's PID rows), which then still count as done."""

    path: Path
    rows: RowSpec = None
    also_by: tuple[str, ...] = ()  # later phases whose rewrite of one of these rows counts


@dataclasses.dataclass(frozen=True)
class Phase:
    name: str
    argv: tuple[str, ...]  # the child's command line
    outputs: tuple[Output, ...] = ()
    after: tuple[str, ...] = ()  # phases whose results this one reads ("*": every earlier one)
    target: Optional[str] = None  # the make target that runs the same command (the table's)


def cli(*args: str) -> tuple[str, ...]:
    """A ballbeam_mjx command line with this interpreter (python3 with PYTHONPATH on the
    GPU machine, the .venv's python on the CPU: whatever runs this command)."""
    return (sys.executable, "-m", "ballbeam_mjx") + args


def _table(name: str, rows: RowSpec, also_by: tuple[str, ...] = ()) -> Output:
    return Output(results.RESULTS_DIR / name, rows, also_by)


def _pid_rows():
    return [results.RowKey.of("pid", "pid", c) for c in PID_CAPS]


def _lqr_rows():
    return [results.RowKey.of("lqr", "full", c) for c in PID_CAPS]


def _rl_row():
    return [results.RowKey.of("rl", "full", RL_V_MAX)]


def _ablation_rows(hypothesis: str):
    def keys():
        from . import ablation  # imports JAX: never at paper's start (its phases need the GPU)
        return [v.key for v in ablation.conditions_for(hypothesis)]
    return keys


def _brax_row():
    from . import brax_ppo  # imports JAX: never at paper's start (its phases need the GPU)
    return [brax_ppo.row_key(RL_V_MAX)]


# Every phase that reads the PID gains comes after tune-pid-cmaes: Table I's PID rows and
# pid_gains.json take CMA-ES's gains at a cap where they win beyond the intervals.
PID_GAINS = ("tune-pid", "tune-pid-cmaes")

PHASES: dict[str, tuple[Phase, ...]] = {
    "gpu": (
        Phase("tune-pid", cli("tune-pid", "--preset", "gpu"),
              (Output(CONFIG_DIR / "pid_gains.json"),
               _table("table1.json", _pid_rows, also_by=("tune-pid-cmaes",))),
              target="tune-pid-gpu"),
        # The hand-tuned gains (the 27-point grid): RL-PID's and CMA-ES's start from manual tuning.
        Phase("tune-pid-hand", cli("tune-pid", "--preset", "hand"),
              (Output(CONFIG_DIR / "pid_hand_gains.json"),), target="tune-pid-hand-gpu"),
        # The second tuner beside the search: the gap decomposition's hand-tuned and CMA-ES
        # rows; Table I's PID rows take its gains only where they win beyond the intervals.
        Phase("tune-pid-cmaes", cli("tune-pid", "--tuner", "cmaes", "--preset", "gpu"),
              (Output(CONFIG_DIR / "pid_cmaes_gains.json"),), after=("tune-pid", "tune-pid-hand"),
              target="tune-pid-cmaes-gpu"),
        Phase("lqr", cli("lqr", "--preset", "gpu"),
              (Output(CONFIG_DIR / "lqr_gains.json"), _table("table3.json", _lqr_rows)),
              after=PID_GAINS, target="lqr-gpu"),
        Phase("train", cli("train", "--preset", "gpu", "--fresh", "--write-results"),
              (_table("table1.json", _rl_row),), target="train-gpu"),
        # Stock Brax PPO at Table I's budget (its ppo.train on this jax: brax_env.py).
        Phase("brax-ppo", cli("brax-ppo", "--preset", "gpu", "--out-dir",
                              results.RESULTS_DIR.relative_to(REPO_ROOT).as_posix()),
              (_table("table1.json", _brax_row), _table("brax_ppo_history.json", None)),
              target="brax-ppo-gpu"),
        Phase("sensing", cli("sensing", "--preset", "gpu"),
              (_table("table5.json", ALL_ROWS), Output(CONFIG_DIR / "pid_filtered_gains.json")),
              after=PID_GAINS + ("lqr", "train"), target="sensing-gpu"),
        Phase("robustness", cli("robustness", "--preset", "gpu"),
              (_table("table4.json", ALL_ROWS),), after=PID_GAINS + ("lqr", "train"),
              target="robustness-gpu"),
        Phase("ablation", cli("ablation", "--preset", "gpu", "--hypothesis", "all"),
              (_table("table2.json", _ablation_rows("all")),),
              after=PID_GAINS + ("tune-pid-hand",), target="ablation-gpu"),
        Phase("obs", cli("ablation", "--preset", "gpu", "--hypothesis", "obs"),
              (_table("table3.json", _ablation_rows("obs")),), after=("train",),
              target="obs-ablation-gpu"),
        Phase("report", cli("report"), after=("*",), target="report-gpu"),
    ),
    "cpu": (
        Phase("sim2sim", cli("sim2sim"), (_table("sim2sim.json", None),), target="sim2sim"),
        Phase("eval", cli("eval"), target="eval"),
        Phase("report", cli("report"), after=("*",), target="report"),
    ),
}


# ---- the commit and the skip rule ------------------------------------------------------------

def code_commit(root: Path = REPO_ROOT) -> str:
    """The newest commit that changed anything outside NOT_CODE (so committing the
    results of a first call keeps the commit of the second), with '+dirty' when tracked
    files outside them differ from HEAD; BALLBEAM_GIT_COMMIT when set (the GPU machine's
    copy has no .git)."""
    if os.environ.get("BALLBEAM_GIT_COMMIT"):
        return os.environ["BALLBEAM_GIT_COMMIT"]
    code = ["--", "."] + [f":(exclude){p}" for p in NOT_CODE]
    try:
        head = _git(root, "log", "-1", "--format=%H", *code) or _git(root, "rev-parse", "HEAD")
        dirty = _git(root, "status", "--porcelain", "--untracked-files=no", *code)
        return head + ("+dirty" if dirty else "")
    except (OSError, subprocess.CalledProcessError):
        return "unknown"


def _git(root: Path, *args: str) -> str:
    return subprocess.run(["git", *args], cwd=root, capture_output=True, text=True,
                          check=True).stdout.strip()


def clean(commit: str) -> bool:
    return commit not in ("", "unknown") and not commit.endswith("+dirty")


def _written_by(doc, phase: str, commit: str) -> bool:
    prov = doc.get("provenance") if isinstance(doc, dict) else None
    return (isinstance(prov, dict) and prov.get("git_commit") == commit
            and str(prov.get("command", "")).endswith(f"(phase {phase})"))


def carries(out: Output, phase: str, commit: str) -> bool:
    """Whether ``out`` holds what ``phase`` wrote at ``commit`` (rule 1 of the docstring)."""
    try:
        doc = json.loads(Path(out.path).read_text())
    except (OSError, ValueError):
        return False
    rows = doc.get("rows") if isinstance(doc.get("rows"), list) else []
    if out.rows is None:
        return _written_by(doc, phase, commit)
    if out.rows == ALL_ROWS:
        return _written_by(doc, phase, commit) and all(
            _written_by(r, phase, commit) for r in rows if "source" not in r)
    rows = [r for r in rows if isinstance(r, dict)]
    by_key = {results.row_key(r): r for r in rows}
    by_name = {r.get("name"): r for r in rows}
    found = lambda k: (by_key if isinstance(k, results.RowKey) else by_name).get(k)
    writers = (phase,) + out.also_by
    return all(found(k) is not None and _row_ok(found(k), writers, commit) for k in out.rows())


def _row_ok(row: dict, writers: Sequence[str], commit: str) -> bool:
    """A row one of ``writers`` wrote at ``commit``, or copied (``source``) from a row made then."""
    if "source" in row:
        return (row.get("provenance") or {}).get("git_commit") == commit
    return any(_written_by(row, w, commit) for w in writers)


def _last_ran(record: dict, name: str) -> int:
    attempts = record["phases"].get(name, {}).get("attempts", [])
    return max((a["call"] for a in attempts if a["status"] == "ran"), default=0)


def _deps(phase: Phase, phases: Sequence[Phase]) -> Sequence[str]:
    """The phases whose results ``phase`` reads ("*": every one before it)."""
    names = [p.name for p in phases]
    return names[:names.index(phase.name)] if "*" in phase.after else phase.after


def done(phase: Phase, phases: Sequence[Phase], record: dict, commit: str) -> bool:
    """Whether ``phase`` is skipped at ``commit`` (the rule of the module docstring)."""
    if not clean(commit) or record.get("commit") != commit:
        return False
    mine = _last_ran(record, phase.name)
    if mine == 0 or any(_last_ran(record, d) > mine for d in _deps(phase, phases)):
        return False
    return all(carries(o, phase.name, commit) for o in phase.outputs)


# ---- the record -------------------------------------------------------------------------------

RECORD_DIR = results.RESULTS_DIR


def record_path(slug: str, out_dir: Optional[Path] = None) -> Path:
    """paper_<device>.json, the device named as bench_<device>.json names it."""
    return Path(out_dir or RECORD_DIR) / f"paper_{slug}.json"


def _read(path: Path) -> Optional[dict]:
    try:
        record = json.loads(Path(path).read_text())
    except (OSError, ValueError):
        return None
    return record if isinstance(record, dict) else None


def last_walls(record: Optional[dict]) -> dict:
    """Per phase, the wall seconds of its last finished run in ``record`` (or, for a phase
    that did not run there, in the records before it), raised to the longest attempt that
    failed after it: what a call expects it to take. An attempt cut off by a machine's time
    limit ran that long without finishing (a first run on a new machine compiles on empty
    caches), so planning with the shorter finished run would start it only to cut it off
    again."""
    if not record:
        return {}
    walls = dict(record.get("previous_wall_s") or {})
    for name, entry in (record.get("phases") or {}).items():
        for attempt in entry.get("attempts", []):
            if attempt.get("status") == "ran":
                walls[name] = attempt["wall_s"]
            elif attempt.get("status") == "failed":
                walls[name] = max(walls.get(name, 0.0), attempt["wall_s"])
    return walls


def load_record(path: Path, commit: str) -> dict:
    """The record of the earlier calls at ``commit``; a new one at another commit, which
    keeps the old one's phase times (``previous_wall_s``) for ``--time-limit-s``."""
    record = _read(path)
    if record is None or record.get("commit") != commit:
        return {"commit": commit, "device": None, "total_wall_s": 0.0, "phases": {},
                "calls": [], "previous_wall_s": last_walls(record)}
    return record


def expected_walls(record: dict, record_file: Path) -> dict:
    """Phase times to plan a call with: this device's record, and for a phase it has never
    timed the slowest time another device's record in the same folder shows."""
    others: dict = {}
    for path in Path(record_file).parent.glob("paper_*.json"):
        if path != Path(record_file):
            for name, s in last_walls(_read(path)).items():
                others[name] = max(others.get(name, 0.0), s)
    return dict(others, **last_walls(record))


def add_attempt(record: dict, name: str, call: int, status: str, wall_s: float,
                error: Optional[str] = None) -> None:
    """One attempt of a phase. Its status is that of its last attempt that was not a skip;
    its wall seconds, and the record's total, the sum over every attempt of every call
    (time spent, cut-off attempts included)."""
    entry = record["phases"].setdefault(name, {"status": status, "wall_s": 0.0, "attempts": []})
    entry["attempts"].append({"call": call, "status": status, "wall_s": round(wall_s, 2),
                              **({"error": error} if error else {})})
    worked = [a["status"] for a in entry["attempts"] if a["status"] != "skipped"]
    entry["status"] = worked[-1] if worked else "skipped"
    entry["wall_s"] = round(sum(a["wall_s"] for a in entry["attempts"]), 2)
    record["total_wall_s"] = round(sum(p["wall_s"] for p in record["phases"].values()), 2)


def _call_of(record: dict, call: int) -> tuple:
    """Call ``call`` of ``record``: its entry and its phases' attempts."""
    return (record["calls"][call - 1], sorted(
        (name, json.dumps(a, sort_keys=True)) for name, entry in record["phases"].items()
        for a in entry["attempts"] if a["call"] == call))


def merge_records(base: dict, other: dict) -> dict:
    """``base`` with ``other``'s calls that it lacks, renumbered after its own: two records
    grown from one (the same commit, device and first calls), as when calls run from two
    copies of the record, become the record of those calls one after another. Each of
    ``other``'s new calls must have started after ``base``'s last (merge the earlier first)."""
    if (base.get("commit"), base.get("device")) != (other.get("commit"), other.get("device")):
        raise ConfigError("paper --merge: the records are of different commits or devices")
    shared = 0
    while (shared < min(len(base["calls"]), len(other["calls"]))
           and _call_of(base, shared + 1) == _call_of(other, shared + 1)):
        shared += 1
    if shared == 0 and base["calls"] and other["calls"]:
        raise ConfigError("paper --merge: the records share no first call")
    new = other["calls"][shared:]
    if new and base["calls"][shared:] and new[0]["started"] < base["calls"][-1]["started"]:
        raise ConfigError("paper --merge: the other record's calls started first; merge the "
                          "other way round")
    out = copy.deepcopy(base)
    for info in new:
        call = len(out["calls"]) + 1
        out["calls"].append(dict(info, call=call))
        for name, entry in other["phases"].items():
            for a in entry["attempts"]:
                if a["call"] == info["call"]:
                    add_attempt(out, name, call, a["status"], a["wall_s"], a.get("error"))
    return out


def longest_chain(phases: Sequence[Phase], walls: dict) -> tuple[float, list[str]]:
    """The longest chain of phases each reading the one before (``after``), by ``walls``
    (seconds per phase; one without a time counts 0): the least time a call of every phase
    could take side by side (--jobs) if no phase slowed another."""
    ends: dict = {}
    for phase in phases:  # the list depends backwards: a phase's inputs come before it
        before = max((ends[d] for d in _deps(phase, phases) if d in ends), default=(0.0, []))
        ends[phase.name] = (before[0] + walls.get(phase.name, 0.0), before[1] + [phase.name])
    return max(ends.values(), default=(0.0, []))


def chain_md(record: dict, phases: Sequence[Phase]) -> str:
    """PERF.md's line on ``record``: its longest chain against the sum of its phases."""
    walls = last_walls(record)
    seconds, names = longest_chain(phases, walls)
    named = [n for n in names if n in walls]
    return (f"Longest chain of phases that read one another (`paper.longest_chain`, "
            f"{record['device']} at {record['commit'][:7]}): **{' -> '.join(named)}, "
            f"{seconds:.0f} s**, of {sum(walls.values()):.0f} s for every phase run once.")


# ---- running --------------------------------------------------------------------------------

class _Stopped(Exception):
    """SIGTERM (the time limit of experiments/device/run.sh) while a phase runs."""


@contextlib.contextmanager
def _sigterm_raises():
    """SIGTERM as an exception, so that a cut-off call still writes its record."""
    def handler(signum, frame):
        raise _Stopped("SIGTERM")
    try:
        old = signal.signal(signal.SIGTERM, handler)
    except ValueError:  # not the main thread: leave the signal alone
        old = None
    try:
        yield
    finally:
        if old is not None:
            signal.signal(signal.SIGTERM, old)


@dataclasses.dataclass
class _Child:
    """A phase's child process under way in this call."""
    phase: Phase
    tag: str
    proc: subprocess.Popen
    t0: float
    relay: Optional[threading.Thread] = None


# Phases side by side (--jobs > 1) on one GPU: JAX's default preallocation (75% of the
# card's memory for each process) would leave the second process too little, so a child
# allocates what it uses instead, unless the caller's environment says how to allocate.
SHARED_GPU_ENV = {"XLA_PYTHON_CLIENT_PREALLOCATE": "false"}
_ALLOCATOR_VARS = ("XLA_PYTHON_CLIENT_PREALLOCATE", "XLA_PYTHON_CLIENT_MEM_FRACTION",
                   "XLA_PYTHON_CLIENT_ALLOCATOR")
POLL_S = 0.2  # how often a call looks for a phase that has ended


def child_env(env: dict, jobs: int) -> dict:
    """The phases' environment: ``env``, with SHARED_GPU_ENV when several run at once."""
    if jobs == 1 or any(k in env for k in _ALLOCATOR_VARS):
        return env
    return dict(env, **SHARED_GPU_ENV)


def start_phase(phase: Phase, env: dict, tag: str, log, side_by_side: bool) -> _Child:
    """The phase's child process. Side by side, its output comes line by line through a
    thread that puts the phase's name before each line (the log tells the phases apart);
    alone, it writes to this process's streams as it is."""
    if not side_by_side:
        return _Child(phase, tag, subprocess.Popen(phase.argv, cwd=REPO_ROOT, env=env),
                      time.time())
    proc = subprocess.Popen(phase.argv, cwd=REPO_ROOT, env=env, stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, text=True, errors="replace")
    relay = threading.Thread(target=_relay, args=(proc.stdout, f"{phase.name} | ", log),
                             daemon=True)
    relay.start()
    return _Child(phase, tag, proc, time.time(), relay)


def _relay(stream, prefix: str, log) -> None:
    for line in stream:
        log(prefix + line.rstrip("\n"))


def _wait_any(running: Sequence[_Child]) -> _Child:
    """The first of ``running`` to end (its output relayed to the last line)."""
    while True:
        for child in running:
            if child.proc.poll() is not None:
                if child.relay is not None:
                    child.relay.join()
                return child
        time.sleep(POLL_S)


def _stop(child: _Child) -> None:
    """A child cut off with its call: SIGTERM (usually sent already: timeout signals the
    process group), SIGKILL after 30 s."""
    child.proc.terminate()
    try:
        child.proc.wait(30)
    except subprocess.TimeoutExpired:
        child.proc.kill()
        child.proc.wait()


def select(phases: Sequence[Phase], only: Optional[str]) -> list[Phase]:
    """The phases named in ``only`` (comma-separated), in the list's order; all without."""
    if not only:
        return list(phases)
    names = [n.strip() for n in only.split(",") if n.strip()]
    known = [p.name for p in phases]
    bad = [n for n in names if n not in known]
    if bad:
        raise ConfigError(f"unknown phase(s) {bad}: choose from {known}")
    return [p for p in phases if p.name in names]


def _shown(argv: Sequence[str]) -> str:
    argv = ["python"] + list(argv[1:]) if argv and argv[0] == sys.executable else argv
    return " ".join(shown(a) for a in argv)


def run(phases: Sequence[Phase], commit: str, device: str, record_file: Path, command: str,
        only: Optional[str] = None, force: bool = False, time_limit_s: Optional[float] = None,
        jobs: int = 1, log=print) -> dict:
    """Every (or each ``only``) phase in order, skipping the done ones unless ``force``;
    the record written after each. Up to ``jobs`` phases run at once, each as soon as the
    phases it reads (``after``) have ended in this call: with 1, one after another in the
    list's order. A failed phase ends the call with a ConfigError once the phases already
    running beside it have ended; none starts after it. A phase that would not end within
    ``time_limit_s`` of the call's start by its last recorded time is not started (a
    machine's time limit would cut it off), nor is any phase after it that reads its
    results; the later phases that fit still run, and the call then ends with a ConfigError
    naming those left for the next call. Side by side, a phase's recorded time is the one it
    took beside the others, and the record's total adds their overlapping times."""
    chosen = select(phases, only)
    record = load_record(record_file, commit)
    expected = expected_walls(record, record_file) if time_limit_s is not None else {}
    info = {"call": len(record["calls"]) + 1, "command": command, "outcome": "running",
            "wall_s": 0.0, "jobs": jobs,
            "started": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds")}
    record.update(device=device, order=[p.name for p in phases])
    record["calls"].append(info)
    if not clean(commit):
        log(f"paper: commit {commit!r} is not a clean commit: every phase runs")
    c = _Call(phases, chosen, record, info["call"], commit, force, expected, time_limit_s,
              record_file, command, child_env(dict(os.environ, BALLBEAM_GIT_COMMIT=commit), jobs),
              jobs, log, time.time(), pending=list(chosen))
    try:
        with _sigterm_raises():
            _run_phases(c)
        if c.failure:
            raise c.failure
        if c.left:
            raise ConfigError(_left_message(c.left))
        info["outcome"] = "done"
    except (_Stopped, KeyboardInterrupt) as err:
        if not c.running and isinstance(err, KeyboardInterrupt):
            raise
        cut = [_cut_off(c, child, f"cut off by {str(err) or 'Ctrl-C'}") for child in c.running]
        info["outcome"] = str(cut[0]) if cut else "cut off by SIGTERM between phases"
        raise (cut[0] if cut else ConfigError(
            "paper: cut off by SIGTERM between phases; run it again to continue"))
    except ConfigError as err:
        info["outcome"] = str(err)
        raise
    finally:
        info["wall_s"] = round(time.time() - c.t0, 2)
        results.atomic_write_json(record_file, record)
    log(f"paper: done at {commit[:12]}: {c.counts['ran']} ran, {c.counts['skipped']} skipped; "
        f"{info['wall_s']:.0f} s this call, {record['total_wall_s']:.0f} s of phases over "
        f"{c.call} call(s); record {shown(record_file)}")
    return record


@dataclasses.dataclass
class _Call:
    """One call of ``run`` as its phases start and end."""
    phases: Sequence[Phase]
    chosen: Sequence[Phase]
    record: dict
    call: int
    commit: str
    force: bool
    expected: dict
    time_limit_s: Optional[float]
    record_file: Path
    command: str
    env: dict
    jobs: int
    log: Callable
    t0: float
    pending: list
    running: list = dataclasses.field(default_factory=list)
    left: dict = dataclasses.field(default_factory=dict)
    counts: dict = dataclasses.field(default_factory=lambda: {"ran": 0, "skipped": 0})
    failure: Optional[ConfigError] = None


def _run_phases(c: _Call) -> None:
    """Start what is due, wait for a phase to end, again, until none is left to start."""
    while c.pending or c.running:
        for phase in [] if c.failure else list(c.pending):
            if len(c.running) == c.jobs:
                break
            if _due(phase, c.phases, c.pending, c.running):
                c.pending.remove(phase)
                _begin(c, phase)
        if not c.running:
            break  # a phase failed: what is still pending does not start
        child = _wait_any(c.running)
        c.running.remove(child)
        code = child.proc.returncode
        ended = _ended(c, child, None if code == 0 else f"exit status {code}")
        c.failure = c.failure or ended
        c.counts["ran"] += code == 0


def _begin(c: _Call, phase: Phase) -> None:
    """A due phase: not started (it would not fit), skipped (done), or started."""
    tag = f"paper [{c.chosen.index(phase) + 1}/{len(c.chosen)}] {phase.name}"
    why = _wont_fit(phase, c.phases, c.record, c.commit, c.force, c.expected, c.time_limit_s,
                    time.time() - c.t0, c.left)
    if why:
        c.left[phase.name] = why
        c.log(f"{tag}: not started ({why})")
    elif not c.force and done(phase, c.phases, c.record, c.commit):
        add_attempt(c.record, phase.name, c.call, "skipped", 0.0)
        results.atomic_write_json(c.record_file, c.record)
        c.log(f"{tag}: skipped (done at {c.commit[:12]})")
        c.counts["skipped"] += 1
    else:
        c.log(f"{tag}: {_shown(phase.argv)}")
        env = dict(c.env, BALLBEAM_COMMAND=f"{c.command} (phase {phase.name})")
        c.running.append(start_phase(phase, env, tag, c.log, side_by_side=c.jobs > 1))


def _due(phase: Phase, phases: Sequence[Phase], pending: Sequence[Phase],
         running: Sequence[_Child]) -> bool:
    """Whether every phase whose results ``phase`` reads has ended in this call (or is not
    one of its phases)."""
    waiting = {p.name for p in pending} | {c.phase.name for c in running}
    return not waiting.intersection(_deps(phase, phases))


def _ended(c: _Call, child: _Child, error: Optional[str]) -> Optional[ConfigError]:
    """A phase's end on record (and in the log); a failure as the call's one-line error."""
    wall = time.time() - child.t0
    add_attempt(c.record, child.phase.name, c.call, "failed" if error else "ran", wall, error)
    results.atomic_write_json(c.record_file, c.record)
    if error is None:
        c.log(f"{child.tag}: ran in {wall:.0f} s")
        return None
    again = ("run the same command again to continue" if error.startswith("cut off")
             else "its output is above")
    return ConfigError(f"paper: phase {child.phase.name} failed ({error}) after {wall:.0f} s; "
                       f"{again} (record {shown(c.record_file)})")


def _cut_off(c: _Call, child: _Child, why: str) -> ConfigError:
    _stop(child)
    if child.relay is not None:
        child.relay.join(5)
    return _ended(c, child, why)


def _wont_fit(phase: Phase, phases: Sequence[Phase], record: dict, commit: str, force: bool,
              expected: dict, time_limit_s: Optional[float], elapsed: float,
              left: dict) -> Optional[str]:
    """Why a due phase is not started in this call (None: it starts, or is skipped)."""
    if not force and done(phase, phases, record, commit):
        return None
    waiting = [d for d in _deps(phase, phases) if d in left]
    if waiting:
        return f"it reads the results of {', '.join(waiting)}"
    need = expected.get(phase.name)
    if time_limit_s is None or need is None or need <= time_limit_s - elapsed:
        return None
    return (f"it took {need:.0f} s when it last ran; {max(0.0, time_limit_s - elapsed):.0f} s "
            f"of --time-limit-s {time_limit_s:.0f} left")


def _left_message(left: dict) -> str:
    first, *rest = left
    later = f"; also left: {', '.join(rest)}" if rest else ""
    return (f"paper: stopped before phase {first} ({left[first]}){later}; "
            "run the same command again to continue")


# ---- command --------------------------------------------------------------------------------

def probe_device() -> tuple[str, str]:
    """(slug, name) of the device the phases will see, asked of a child process: this one
    never starts JAX, whose GPU memory the phases need."""
    code = ("import json; from ballbeam_mjx import results; "
            "print(json.dumps([results.device_slug(), results.device_name()]))")
    out = subprocess.run([sys.executable, "-c", code], cwd=REPO_ROOT, capture_output=True, text=True)
    if out.returncode != 0:
        last = (out.stderr.strip().splitlines() or ["no output"])[-1]
        raise ConfigError(f"paper: JAX did not start in a child process: {last}")
    slug, name = json.loads(out.stdout.strip().splitlines()[-1])
    return slug, name


def add_parser(sub, common) -> None:
    p = sub.add_parser("paper", help="every result of the paper, phase by phase, skipping the "
                                     "phases done at this commit -> paper_<device>.json")
    common(p)
    p.add_argument("--device", choices=sorted(PHASES), default="cpu",
                   help="gpu: tune-pid, tune-pid-hand, tune-pid-cmaes, lqr, train, brax-ppo, "
                        "sensing, robustness, ablation, obs, report; cpu: sim2sim, eval, report "
                        "(default cpu)")
    p.add_argument("--only", help="comma-separated phases to run (others untouched)")
    p.add_argument("--force", action="store_true", help="run the chosen phases even when done")
    p.add_argument("--time-limit-s", type=float,
                   help="start a phase only when its last recorded time fits in what is left "
                        "of this many seconds (a machine's time limit: no phase is cut off)")
    p.add_argument("--jobs", type=int, default=1,
                   help="run up to this many phases at once, each when the phases it reads "
                        "have ended (default 1: one after another)")
    p.add_argument("--merge", nargs=2, metavar=("RECORD", "OTHER"),
                   help="write OTHER's calls that RECORD lacks into RECORD (two paper_<device>"
                        ".json grown from one, e.g. from two copies of it) and run nothing")
    p.set_defaults(func=cmd_paper)


def cmd_paper(args, settings) -> None:
    if args.overrides or args.goal is not None or args.mjcf or args.episodes is not None:
        raise ConfigError("paper runs each phase with its own defaults: no --set, --goal, "
                          "--mjcf or --episodes (run the phase's own command for those)")
    if args.merge:
        base, other = (_read(Path(f)) for f in args.merge)
        if base is None or other is None:
            raise ConfigError(f"paper --merge: {' and '.join(args.merge)} must be paper records")
        results.atomic_write_json(Path(args.merge[0]), merge_records(base, other))
        return
    phases = PHASES[args.device]
    select(phases, args.only)  # a bad --only or --time-limit-s fails before JAX starts
    if args.time_limit_s is not None and not args.time_limit_s > 0:
        raise ConfigError(f"--time-limit-s must be positive, got {args.time_limit_s}")
    if args.jobs < 1:
        raise ConfigError(f"--jobs must be at least 1, got {args.jobs}")
    slug, name = probe_device()
    if args.device == "gpu" and slug == "cpu":
        raise ConfigError("paper --device gpu needs a GPU and JAX sees only the CPU "
                          "(the CPU's part is `make paper`)")
    command = os.environ.get("BALLBEAM_COMMAND") or f"python -m ballbeam_mjx paper --device {args.device}"
    run(phases, code_commit(), name, record_path(slug), command, args.only, args.force,
        args.time_limit_s, args.jobs)


if __name__ == "__main__":  # the code's commit, the BALLBEAM_GIT_COMMIT for the GPU machine
    print(code_commit())
