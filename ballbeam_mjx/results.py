"""Result files (docs/task.md): one schema, provenance on every file, atomic writes."""

from __future__ import annotations

import datetime
import functools
import glob
import json
import os
import re
import subprocess
import tempfile
import types
from pathlib import Path
from typing import Any, NamedTuple, Optional, Sequence

import jax
import mujoco
import numpy as np

from . import faults, registry, runlock
from .cap import VelocityCap
from .config import REPO_ROOT, ConfigError, EvalConfig, shown, to_dict
from .env import straight_line_linalg, unrolled
from .paths import POLICY_DIR, RESULTS_DIR, RUNS_DIR  # noqa: F401 (results.RESULTS_DIR, ...)
METRIC_KEYS = ("SR", "SE_mm", "CONT_s", "CLIT_s", "FR")


@functools.lru_cache(maxsize=None)
def git_commit() -> str:
    """HEAD's hash, with '+dirty' if tracked files differ from it, read once per process
    (the CLI reads it at start: the code that ran, not the tree when a long job ends). A
    copy of the tree without .git (the GPU machine) is told it through BALLBEAM_GIT_COMMIT."""
    if os.environ.get("BALLBEAM_GIT_COMMIT"):
        return os.environ["BALLBEAM_GIT_COMMIT"]
    try:
        head = subprocess.run(["git", "rev-parse", "HEAD"], cwd=REPO_ROOT, capture_output=True,
                              text=True, check=True).stdout.strip()
        dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"],
                               cwd=REPO_ROOT, capture_output=True, text=True).stdout.strip()
        return head + ("+dirty" if dirty else "")
    except (OSError, subprocess.CalledProcessError):
        return "unknown"


def device_name() -> str:
    d = jax.devices()[0]
    return f"{d.platform}:{getattr(d, 'device_kind', d.platform)} x{jax.device_count()}"


def device_slug() -> str:
    """The device as result file names spell it: 'cpu', 'nvidia_h100_80gb_hbm3' (bench_<slug>.json,
    paper_<slug>.json)."""
    if jax.default_backend() == "cpu":
        return "cpu"
    return re.sub(r"[^A-Za-z0-9]+", "_", jax.devices()[0].device_kind).strip("_").lower()


def physics_as_run(config: Any) -> Optional[dict]:
    """What the physics' device-dependent defaults (None: on an accelerator) resolved to in
    this process, for a config holding an env config (``config["env"]`` or ``config.env``):
    {"unroll_substeps": bool, "small_linalg": bool}; None without one. A record without
    it was made when None meant the library's Cholesky everywhere."""
    env = config.get("env") if isinstance(config, dict) else getattr(config, "env", None)
    physics = env.get("physics") if isinstance(env, dict) else getattr(env, "physics", None)
    if physics is None:
        return None
    if isinstance(physics, dict):
        physics = types.SimpleNamespace(unroll_substeps=physics.get("unroll_substeps"),
                                        small_linalg=physics.get("small_linalg"))
    return {"unroll_substeps": unrolled(physics), "small_linalg": straight_line_linalg(physics)}


def recorded_backend(prov: dict) -> str:
    """The backend a provenance's device ran on, as env's resolvers name it: "cpu" or "gpu"
    (any accelerator)."""
    return "cpu" if str(prov.get("device", "")).startswith("cpu") else "gpu"


def linalg_as_run(prov: dict) -> bool:
    """Whether a row's physics ran MJX's Cholesky as straight-line code: its provenance's
    record of it (results.physics_as_run), or, in a record from before that, an explicit
    ``small_linalg`` (None then meant the library)."""
    ran = prov.get("physics_as_run")
    if ran:
        return bool(ran["small_linalg"])
    physics = (prov.get("config", {}).get("env") or {}).get("physics") or {}
    return bool(physics.get("small_linalg"))


def provenance(config: Any, wall_s: float, seeds: Optional[Sequence[int]] = None,
               command: Optional[str] = None) -> dict:
    return {
        "command": command or runlock.command_line(),
        "git_commit": git_commit(),
        "device": device_name(),
        "jax": jax.__version__,
        "mujoco": mujoco.__version__,
        "xla_flags": os.environ.get("XLA_FLAGS"),  # compiler options change timings
        "seeds": list(seeds) if seeds is not None else None,
        "wall_s": round(float(wall_s), 3),
        "created": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
        "config": to_dict(config),
        "physics_as_run": physics_as_run(config),
    }


def load_per_cap(path: Path, what: str, command: str, parse) -> dict:
    """{cap: parse(entry)} from a committed gains file's "gains" mapping, with a one-line
    error when the file is missing (naming the command that writes it) or corrupt."""
    path = Path(path)
    if not path.is_file():
        raise ConfigError(f"no {what} file at {shown(path)}: run `{command}` first")
    try:
        doc = json.loads(path.read_text())
        return {float(cap): parse(g) for cap, g in doc["gains"].items()}
    except (json.JSONDecodeError, KeyError, TypeError, ValueError) as err:
        raise ConfigError(f"corrupt {what} file {shown(path)}: {err}") from err


def _write_error(path: Path, err: OSError) -> ConfigError:
    """A failed write (a full disk, a read-only folder) as the CLI's one line, exit 2."""
    return ConfigError(f"cannot write {path}: {err.strerror or err}")


def check_writable(dirs: Sequence[Optional[Path]]) -> None:
    """Fail at the start, with one line, where an output folder cannot be written (create
    it, write, fsync and remove a probe file): a job that found out at its first result
    file would have spent its budget first."""
    for d in dict.fromkeys(Path(x).resolve() for x in dirs if x is not None):
        probe = d / f".probe.{os.getpid()}.tmp"
        try:
            d.mkdir(parents=True, exist_ok=True)
            with open(probe, "wb") as f:
                f.write(b"probe")
                f.flush()
                os.fsync(f.fileno())
            probe.unlink()
        except OSError as err:
            if probe.is_file():
                probe.unlink()
            raise _write_error(d, err) from err


_TEMP_TAIL = re.compile(r"(\d+)\.[^.]+\.tmp")  # <pid>.<mkstemp's random part>.tmp


def _remove_stale_temps(path: Path) -> None:
    """The temporaries of ``path`` that killed writers left (their PID is gone)."""
    prefix = f".{path.name}."
    for tmp in path.parent.glob(f".{glob.escape(path.name)}.*.tmp"):
        m = _TEMP_TAIL.fullmatch(tmp.name[len(prefix):])
        if m is None:
            continue
        try:
            os.kill(int(m.group(1)), 0)
        except ProcessLookupError:
            tmp.unlink(missing_ok=True)
        except OSError:
            pass  # alive (another user's process): its write is under way


def atomic_write_bytes(path: Path, data: bytes) -> None:
    """Write to a temporary file in the same folder (fsynced), then rename: a reader sees
    the old file or the new one, never half a file, whenever the writer dies. A killed
    writer leaves its hidden temporary (.<name>.<pid>.<random>.tmp), which the next write
    of the same file removes. A failed write is a one-line ConfigError naming the file,
    the old file untouched."""
    path = Path(path)
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        _remove_stale_temps(path)
        fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.{os.getpid()}.",
                                   suffix=".tmp")
    except OSError as err:
        raise _write_error(path, err) from err
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data[:len(data) // 2])
            f.flush()
            faults.point("write", path)  # a test's kill lands here, half the file written
            f.write(data[len(data) // 2:])
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException as err:
        if os.path.exists(tmp):
            os.unlink(tmp)
        if isinstance(err, OSError):
            raise _write_error(path, err) from err
        raise


def atomic_write_json(path: Path, obj: Any) -> None:
    atomic_write_bytes(path, (json.dumps(obj, indent=2, default=_json_default) + "\n").encode())


def _json_default(x):
    if isinstance(x, (np.floating, np.integer)):
        return x.item()
    if isinstance(x, np.ndarray):
        return x.tolist()
    raise TypeError(f"not JSON serialisable: {type(x)}")


LEVEL = 0.95  # every interval: 95%
BOOTSTRAP_RESAMPLES = 2_000  # over the evaluation set's episodes (1000): the mean's interval
BOOTSTRAP_SEED = 0  # fixed: the interval of the same values is always the same
RATE_KEYS = ("SR", "FR")  # per-episode 0/1 outcomes (a rate: Wilson's interval)


def t_interval(values: Sequence[float], level: float = LEVEL) -> list[float]:
    """The Student-t interval of the mean of ``values`` (the seeds are the samples).

    Why not a bootstrap over seeds: at 5 seeds a percentile bootstrap of the mean covers
    about 83% of the time for a nominal 95% and is about 0.6 of this width; the t-interval's
    coverage is exact for normal values (tests/test_metrics.py measures both)."""
    from scipy import stats  # lazy: half a second to import, and only intervals need it
    x = np.asarray(values, np.float64)
    half = stats.t.ppf(0.5 + level / 2, len(x) - 1) * x.std(ddof=1) / np.sqrt(len(x))
    return [float(x.mean() - half), float(x.mean() + half)]


def wilson(successes: float, n: int, level: float = LEVEL) -> list[float]:
    """Wilson's score interval of a rate (successes of n episodes), in %: close to its
    nominal coverage at any rate, 0% and 100% included (a normal interval has zero width
    there)."""
    from scipy import stats  # lazy: half a second to import, and only intervals need it
    z = stats.norm.ppf(0.5 + level / 2)
    p = successes / n
    centre = (p + z * z / (2 * n)) / (1 + z * z / n)
    half = z / (1 + z * z / n) * np.sqrt(p * (1 - p) / n + z * z / (4 * n * n))
    return [float(100 * max(0.0, centre - half)), float(100 * min(1.0, centre + half))]


def episode_interval(key: str, values) -> list[float]:
    """The 95% interval of one run's metric over the evaluation episodes: Wilson's for the
    rates (SR, FR, from the 0/1 outcomes), a percentile bootstrap of the mean otherwise (SE,
    CONT, CLIT: 1000 episodes are enough samples for its coverage)."""
    x = np.asarray(values, np.float64)
    if key in RATE_KEYS:
        return wilson(float(x.sum()), len(x))
    rng = np.random.default_rng(BOOTSTRAP_SEED)
    means = x[rng.integers(0, len(x), (BOOTSTRAP_RESAMPLES, len(x)))].mean(1)
    lo, hi = np.percentile(means, [100 * (1 - LEVEL) / 2, 100 * (1 + LEVEL) / 2])
    return [float(lo), float(hi)]


def percentile_bootstrap(values: Sequence[float], resamples: int = 10_000) -> list[float]:
    """The percentile bootstrap of the mean over seeds: the interval the tables used before
    the t-interval, kept for the coverage comparison in the tests (it covers too little at
    5 seeds, which is why the verdicts read :func:`interval`)."""
    x = np.asarray(values, np.float64)
    if len(x) < 2:
        return [float(x.mean())] * 2
    rng = np.random.default_rng(BOOTSTRAP_SEED)
    means = x[rng.integers(0, len(x), (resamples, len(x)))].mean(1)
    return [float(v) for v in np.percentile(means, [2.5, 97.5])]


def seed_interval(key: str, per_seed: Sequence[float]) -> list[float]:
    """:func:`t_interval` of a metric's per-seed values, within the metric's range (a rate
    lies in [0, 100] %, the others are >= 0): clipping at a bound the mean cannot cross
    loses no coverage."""
    lo, hi = t_interval(per_seed)
    top = 100.0 if key in RATE_KEYS else float("inf")
    return [max(0.0, lo), min(top, hi)]


def stat(per_seed: Sequence[float], episode_ci: Optional[list] = None,
         key: str = "") -> dict:
    """Mean, sample std (ddof = 1), per-seed values and a 95% interval of the mean.

    Several seeds: the Student-t interval over seeds (:func:`seed_interval`, within the
    range of the metric ``key``). One run (PID,
    LQR, a single seed): its interval over the evaluation episodes when given
    (``episode_ci``, :func:`episode_interval`), else the point."""
    values = np.asarray([float(v) for v in per_seed])
    mean = float(values.mean())
    if len(values) < 2:
        return {"mean": mean, "std": 0.0, "ci95": list(episode_ci or [mean, mean]),
                "per_seed": values.tolist()}
    return {"mean": mean, "std": float(values.std(ddof=1)), "ci95": seed_interval(key, values),
            "per_seed": values.tolist()}


# ---- comparing two rows: the one rule every verdict and finding reads ----------------------
# A difference counts only if it exceeds this many SR points and the 95% intervals are apart;
SR_MARGIN = 5.0
CONT_MARGIN = 0.10  # and CONT (when SR ties) by this fraction of the larger mean
FAILED_FR = 50.0  # a trained row fails when FR >= this in every seed at the nominal condition


def interval(row: dict, key: str) -> tuple[float, float]:
    """The 95% interval a verdict reads for a row's metric, recomputed from what the row
    holds so that every table reads with one convention whatever wrote it: over training
    seeds the Student-t interval of the mean (:func:`seed_interval`); a one-run row (PID,
    LQR) its interval over the evaluation episodes (Wilson's for SR) widened to the values it
    took on further evaluation sets (``eval_seed_spread``), or its point if it holds
    neither."""
    st = row[key]
    if len(st["per_seed"]) > 1:
        return tuple(seed_interval(key, st["per_seed"]))
    lo, hi = st.get("ci95") or [st["mean"]] * 2
    spread = st.get("eval_seed_spread") or []
    return min([lo] + spread), max([hi] + spread)


class Comparison(NamedTuple):
    """Row a against row b: ``sign`` +1 (a better), -1 (b better) or 0 (level); the metric
    that decided (``"SR"``, ``"CONT_s"``, or ``""`` when level); the means and intervals
    read; ``why``, the numbers as a sentence shows them."""
    a: "RowKey"
    b: "RowKey"
    sign: int
    decided_by: str
    means: dict  # metric -> (mean of a, mean of b)
    intervals: dict  # metric -> (interval of a, interval of b)
    why: str


def _ci_text(lo: float, hi: float, prec: int) -> str:
    return "" if lo == hi else f" [{lo:.{prec}f}, {hi:.{prec}f}]"


def compare(a: dict, b: dict) -> Comparison:
    """SR decides if the means differ by more than SR_MARGIN points and the 95% intervals
    (:func:`interval`) do not overlap; otherwise CONT does, if it differs by more than
    CONT_MARGIN of the larger mean and the intervals do not overlap; else level."""
    means, intervals = {}, {}
    for k in ("SR", "CONT_s"):
        means[k] = tuple(float(np.mean(r[k]["per_seed"])) for r in (a, b))
        intervals[k] = (interval(a, k), interval(b, k))
    apart = lambda k: intervals[k][0][1] < intervals[k][1][0] or intervals[k][1][1] < intervals[k][0][0]
    (sa, sb), ((la, ha), (lb, hb)) = means["SR"], intervals["SR"]
    why = f"SR {sa:.1f}{_ci_text(la, ha, 1)} vs {sb:.1f}{_ci_text(lb, hb, 1)}%"
    if abs(sa - sb) > SR_MARGIN and apart("SR"):
        return Comparison(row_key(a), row_key(b), 1 if sa > sb else -1, "SR", means, intervals, why)
    (ca, cb), ((la, ha), (lb, hb)) = means["CONT_s"], intervals["CONT_s"]
    why += f", CONT {ca:.2f}{_ci_text(la, ha, 2)} vs {cb:.2f}{_ci_text(lb, hb, 2)} s"
    if abs(ca - cb) > CONT_MARGIN * max(ca, cb) and apart("CONT_s"):
        return Comparison(row_key(a), row_key(b), 1 if ca < cb else -1, "CONT_s", means,
                          intervals, why)
    return Comparison(row_key(a), row_key(b), 0, "", means, intervals, why)


def training_failed(row: dict) -> bool:
    """A trained (RL) row whose every seed ends early in at least FAILED_FR% of the
    nominal episodes: a training that failed (e.g. learned to drop the ball), not a
    controller to judge. It is marked in the tables and carries no verdict."""
    fr = row.get("FR", {}).get("per_seed") or []
    return row.get("controller") == "rl" and bool(fr) and min(fr) >= FAILED_FR


def best(rows) -> Optional[dict]:
    """The best row whose training did not fail: the one the most others are worse than
    (:func:`compare`), ties by SR, then by CONT."""
    live = [r for r in rows if r and not training_failed(r)]
    if not live:
        return None
    score = lambda r: (sum(compare(r, o).sign for o in live if o is not r),
                       r["SR"]["mean"], -r["CONT_s"]["mean"])
    return max(live, key=score)


# ---- what a row is: its key, and the label it is shown by ------------------------------------
# A row's controller is named in its label by the registry's label (registry.Entry: the
# label, and whether it names the observation); "rl" by its actor (ACTOR_LABELS).
ACTOR_LABELS = {"mlp": "RL", "pid": "RL-PID"}  # any other actor a: "RL a"
# Rows trained by another trainer than RPO (their "trainer" field) are that controller.
TRAINERS = {"brax ppo.train": "brax_ppo"}


class RowKey(NamedTuple):
    """What a result row is, and what tables, the report and the reuse checks join rows on
    (:func:`row_key`): the controller, the observation it reads (observation.SUBSETS), the
    velocity cap (cap.VelocityCap's value: m/s or None), the actor ("mlp", "linear", "pid"
    for RL; "" otherwise) and a tag (how it was made: "noise-trained, memory 4",
    "zero-initialised", "stock"; "" for none). Its :attr:`label` is for display only."""

    controller: str
    obs: Optional[str]
    cap: Optional[float]
    actor: str = ""
    tag: str = ""

    @classmethod
    def of(cls, controller: str, obs: Optional[str], cap, actor: Optional[str] = None,
           tag: str = "") -> "RowKey":
        """A key with its fields in their one spelling: the cap's value, the actor "mlp"
        for an RL row that names none ("" for the other controllers)."""
        actor = actor or ("mlp" if controller == "rl" else "")
        return cls(controller, obs, VelocityCap.parse(cap).value, actor, tag or "")

    @property
    def head(self) -> str:
        """The label's controller part: 'PID', 'RL linear', 'RL-PID', 'Brax PPO'."""
        if self.controller == "rl":
            return ACTOR_LABELS.get(self.actor, f"RL {self.actor}")
        return registry.label(self.controller)

    @property
    def label(self) -> str:
        """The row's name in tables: 'PID, v_max 0.1', 'LQR (full obs), v_max 0.5', 'RL (pid
        obs), no cap', 'RL linear (pid obs, zero-initialised), v_max 0.1', 'RL (pid obs,
        noise-trained, memory 4), v_max 0.5', 'Brax PPO (stock), v_max 0.5'."""
        cap = VelocityCap.parse(self.cap).label
        obs = self.obs if registry.shows_obs(self.controller) else None
        inner = ", ".join(x for x in ((f"{obs} obs" if obs else ""), self.tag) if x)
        return f"{self.head} ({inner}), {cap}" if inner else f"{self.head}, {cap}"


def row_key(row: dict) -> RowKey:
    """A row's key from the fields it carries (a row without "tag" has none: sim2sim's
    rows, which never have one)."""
    controller = TRAINERS.get(row.get("trainer"), row.get("controller") or "")
    return RowKey.of(controller, row.get("obs"), row.get("v_max"), row.get("actor"),
                     row.get("tag", ""))


def label(row: dict) -> str:
    """How a row is shown: its key's label (display only; joins use :func:`row_key`)."""
    return row_key(row).label


def join_key(row: dict) -> tuple:
    """What one table holds once: a row's key, and its condition in a condition grid
    (Tables IV, V)."""
    return row_key(row), row.get("condition")


def key_row(key: RowKey, seeds: Sequence[int], per_seed: Sequence[dict],
            condition: Optional[str] = None, **kw) -> dict:
    """:func:`make_row` of a key: named by its label (" | condition" in a condition grid,
    with the label as ``controller_label``), its key's fields written whole."""
    grid = {} if condition is None else {"condition": condition, "controller_label": key.label}
    name = key.label if condition is None else f"{key.label} | {condition}"
    return make_row(name, key.controller, key.obs, key.cap, seeds, per_seed,
                    **dict(kw, actor=key.actor, tag=key.tag, **grid))


def make_row(name: str, controller: str, obs: str, v_max: Optional[float], seeds: Sequence[int],
             per_seed: Sequence[dict], episodes: Optional[Sequence[dict]] = None,
             spread: Optional[dict] = None, **extra) -> dict:
    """A table row from one summary dict (see evaluate.summarize) per seed.

    ``episodes``: each seed's per-episode metrics (arrays over the evaluation set): every
    metric then carries each seed's interval over the episodes (``per_seed_ci95``), and a
    one-run row has it as its ``ci95``. ``spread``: {evaluation seed: summary} of the same
    controller on further evaluation sets (a one-run row's sensitivity to the set drawn:
    ``eval_seed_spread`` per metric, the seeds in ``spread_eval_seeds``)."""
    row = {"name": name, "controller": controller, "obs": obs, "v_max": v_max,
           "seeds": list(seeds)}
    for key in METRIC_KEYS:
        cis = [episode_interval(key, ep[key]) for ep in episodes] if episodes else None
        row[key] = stat([s[key] for s in per_seed], cis[0] if cis and len(cis) == 1 else None, key)
        if cis:
            row[key]["per_seed_ci95"] = cis
        if spread:
            row[key]["eval_seed_spread"] = [float(s[key]) for s in spread.values()]
    if spread:
        row["spread_eval_seeds"] = [int(k) for k in spread]
    row.update(extra)
    return row


TABLE_LOCK_WAIT_S = 60.0  # a merge takes milliseconds: wait that long for another writer


def write_table(path: Path, table: str, rows: Sequence[dict], eval_cfg: EvalConfig, p_g: float,
                prov: dict, replace_all: bool = False) -> dict:
    """Merge rows into a table file by key (:func:`join_key`; other rows kept, with their
    own provenance), except a row whose policy file a new row's is: that file now holds the
    new row's policy, so the old row describes no file any more.
    A row that has a provenance (copied from another table: ``source``; or trained by its
    own program) keeps it; the others get ``prov``. Under the folder's lock (runlock): two
    jobs merging one file at once would lose rows."""
    with runlock.hold(Path(path).parent, wait_s=TABLE_LOCK_WAIT_S,
                      hint="wait for it or write elsewhere (--out-dir)"):
        return _merge_table(path, table, rows, eval_cfg, p_g, prov, replace_all)


def _merge_table(path: Path, table: str, rows: Sequence[dict], eval_cfg: EvalConfig,
                 p_g: float, prov: dict, replace_all: bool) -> dict:
    path = Path(path)
    old_rows: list = []
    if path.exists() and not replace_all:
        try:
            old_rows = json.loads(path.read_text()).get("rows", [])
        except (json.JSONDecodeError, AttributeError):
            old_rows = []
    new_keys = {join_key(r) for r in rows}
    stamped = [r if "source" in r or "provenance" in r else dict(r, provenance=prov) for r in rows]
    policies = {r["policy"] for r in rows if r.get("policy")}
    merged = [r for r in old_rows
              if join_key(r) not in new_keys and r.get("policy") not in policies] + stamped
    doc = {"table": table,
           "eval": {"episodes": eval_cfg.episodes, "duration_s": eval_cfg.duration_s,
                    "seed": eval_cfg.seed, "p_g": p_g},
           "rows": merged, "provenance": prov}
    atomic_write_json(path, doc)
    return doc


def grid(rows: Sequence[dict]) -> tuple[list, list, dict]:
    """A controller x condition table's (row keys, conditions, row by (key, condition)),
    each in first-seen order: Tables IV and V, their sentences and their figures (which
    show a key by its label)."""
    keys = list(dict.fromkeys(row_key(r) for r in rows))
    conds = list(dict.fromkeys(r["condition"] for r in rows))
    return keys, conds, {(row_key(r), r["condition"]): r for r in rows}


def format_table(rows: Sequence[dict]) -> str:
    """The rows as a fixed-width text table, mean +- std."""
    head = f"{'controller':<34} {'SR %':>15} {'SE mm':>17} {'CONT s':>15} {'CLIT s':>15} {'FR %':>13}"
    lines = [head, "-" * len(head)]
    for r in rows:
        cells = []
        for key, width, prec in (("SR", 15, 1), ("SE_mm", 17, 3), ("CONT_s", 15, 3),
                                 ("CLIT_s", 15, 3), ("FR", 13, 1)):
            s = r[key]
            text = (f"{s['mean']:.{prec}f}" if len(s["per_seed"]) == 1
                    else f"{s['mean']:.{prec}f} +- {s['std']:.{prec}f}")
            cells.append(f"{text:>{width}}")
        lines.append(f"{r['name']:<34} " + " ".join(cells))
    return "\n".join(lines)


def format_grid(labels: Sequence[str], names: Sequence[str], sr) -> str:
    """A controller x condition SR table as fixed-width text, a column per controller
    (``sr[i][j]``: controller i under condition j): Tables IV and V's printed summary."""
    w = max(len(n) for n in names)
    head = f"{'condition':<{w}}  " + "  ".join(f"{l[:26]:>26}" for l in labels)
    lines = [head, "-" * len(head)]
    for j, n in enumerate(names):
        lines.append(f"{n:<{w}}  " + "  ".join(f"{sr[i][j]:>26.1f}" for i in range(len(labels))))
    return "\n".join(lines)
