"""The suite's power, measured: small mutations of the code, each caught by the tests named
for it? (docs/testing.md; not part of the suite: it runs for minutes.)

Each mutation is (name, file, exact old text, new text, test node ids). First every listed
test runs on the unmutated copy (the baseline: it must pass). Then one at a time, on a
copy of the working tree's tracked files in a temporary folder, it replaces the old text
(which must occur exactly once), runs only its tests there (pytest -x, one process), and
puts the file back. Caught: pytest reports failing tests (exit 1). Survived: they pass
(exit 0). Any other exit (a collection error, no test found) is an error of the list, not a
catch. Prints one line per mutation and writes the table, with provenance, atomically:

    PYTHONPATH=$PWD .venv/bin/python tests/mutants/run.py [--only NAME,...] [--out FILE]

The copy's tests share one persistent XLA compilation cache across mutations, so a program
a mutation leaves unchanged compiles once.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import NamedTuple

from ballbeam_mjx import results
from ballbeam_mjx.config import REPO_ROOT

OUT = REPO_ROOT / "experiments" / "results" / "mutation.json"


class Mutation(NamedTuple):
    name: str
    file: str
    old: str
    new: str
    tests: tuple[str, ...]


MUTATIONS = (
    Mutation("pid_integral_sign", "ballbeam_mjx/control/pid.py",
             "return gains.kp * de + gains.kp * dt / gains.ti * e",
             "return gains.kp * de - gains.kp * dt / gains.ti * e",
             ("tests/test_pid.py",)),
    Mutation("pid_derivative_dt", "ballbeam_mjx/control/pid.py",
             "gains.kp * gains.td / dt * dde", "gains.kp * gains.td * dt * dde",
             ("tests/test_pid.py",)),
    Mutation("sr_threshold", "ballbeam_mjx/evaluate.py",
             "(acc.final_abs_e < cfg.success_tol)", "(acc.final_abs_e < cfg.settle_tol)",
             ("tests/test_metrics.py",)),
    Mutation("sr_strict", "ballbeam_mjx/evaluate.py",
             "(acc.final_abs_e < cfg.success_tol)", "(acc.final_abs_e <= cfg.success_tol)",
             ("tests/test_metrics.py",)),
    Mutation("cont_index", "ballbeam_mjx/evaluate.py",
             "(acc.last_out + 1) * dt", "acc.last_out * dt", ("tests/test_metrics.py",)),
    Mutation("settle_zone_inclusive", "ballbeam_mjx/evaluate.py",
             "inside = (abs_e <= settle_tol)", "inside = (abs_e < settle_tol)",
             ("tests/test_metrics.py",)),
    Mutation("privileged_critic_input", "ballbeam_mjx/rpo.py",
             'value_obs_key="privileged_state"', 'value_obs_key="state"',
             ("tests/test_rpo.py::test_the_critic_reads_the_privileged_vector_the_actor_its_own",)),
    Mutation("rpo_alpha_dropped", "ballbeam_mjx/rpo.py",
             "rpo_network(nets, cfg.rpo_alpha, jax.random.fold_in(key, 7))",
             "rpo_network(nets, 0.0, jax.random.fold_in(key, 7))",
             ("tests/test_rpo.py::test_rpo_loss_is_the_hand_written_ppo_loss_on_its_perturbed_policy",)),
    Mutation("rpo_alpha_one_sided", "ballbeam_mjx/rpo.py",
             "minval=-alpha, maxval=alpha", "minval=0.0, maxval=alpha",
             ("tests/test_rpo.py::test_rpo_perturbation_is_uniform_over_plus_minus_alpha",)),
    Mutation("rpo_alpha_halved", "ballbeam_mjx/rpo.py",
             "minval=-alpha, maxval=alpha", "minval=-alpha / 2, maxval=alpha / 2",
             ("tests/test_rpo.py::test_rpo_perturbation_is_uniform_over_plus_minus_alpha",)),
    Mutation("observation_field_order", "ballbeam_mjx/observation.py",
             "    theta: Any  # rad, the beam angle\n    omega: Any  # rad/s, the beam's rate\n",
             "    omega: Any  # rad/s, the beam's rate\n    theta: Any  # rad, the beam angle\n",
             ("tests/test_observation.py",)),
    Mutation("run_lock_shared", "ballbeam_mjx/runlock.py",
             "fcntl.LOCK_EX | fcntl.LOCK_NB", "fcntl.LOCK_SH | fcntl.LOCK_NB",
             ("tests/test_faults.py::test_lock_nests_and_a_killed_holder_blocks_nothing",)),
    Mutation("atomic_write_no_rename", "ballbeam_mjx/results.py",
             "        os.replace(tmp, path)\n",
             "        Path(path).write_bytes(Path(tmp).read_bytes())\n",
             ("tests/test_faults.py::test_a_failed_write_is_one_line_and_keeps_the_old_file",)),
    Mutation("writable_probe_unsynced", "ballbeam_mjx/results.py",
             "                os.fsync(f.fileno())\n            probe.unlink()",
             "                pass\n            probe.unlink()",
             ("tests/test_faults.py::test_unwritable_output_fails_before_training",)),
    Mutation("velocity_cap_one_sided", "ballbeam_mjx/env.py",
             "jnp.clip(base + a, -state.v_max, state.v_max)",
             "jnp.minimum(base + a, state.v_max)",
             ("tests/test_env.py",)),
    Mutation("brax_actor_input_reordered", "ballbeam_mjx/experiments/brax_ppo.py",
             '"state": observation.actor_input(full_obs, shown, obs_idx)',
             '"state": observation.actor_input(full_obs, shown, obs_idx)[::-1]',
             ("tests/test_brax_env.py::test_policy_controller_is_the_numpy_actor",)),
    Mutation("paper_jobs_ignore_after", "ballbeam_mjx/experiments/paper.py",
             "    return not waiting.intersection(_deps(phase, phases))",
             "    return True",
             ("tests/test_paper.py::test_jobs_run_phases_side_by_side_after_what_they_read",)),
    Mutation("paper_jobs_start_after_failure", "ballbeam_mjx/experiments/paper.py",
             "for phase in [] if c.failure else list(c.pending):", "for phase in list(c.pending):",
             ("tests/test_paper.py::test_jobs_a_failure_lets_the_running_phases_end_and_starts_no_more",)),
    Mutation("paper_jobs_cut_off_one", "ballbeam_mjx/experiments/paper.py",
             "for child in c.running]", "for child in c.running[:1]]",
             ("tests/test_paper.py::test_cut_off_call_keeps_its_record",)),
)


def _copy_tree(dest: Path) -> None:
    """The working tree's tracked files (as they are now, edits included)."""
    listed = subprocess.run(["git", "ls-files", "-z"], cwd=REPO_ROOT, check=True,
                            capture_output=True).stdout.decode().split("\0")
    for rel in filter(None, listed):
        src = REPO_ROOT / rel
        if src.is_file():
            (dest / rel).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(src, dest / rel)


def _run_one(m: Mutation, tree: Path, env: dict) -> dict:
    """Apply ``m`` in ``tree``, run its tests, restore the file."""
    path = tree / m.file
    text = path.read_text()
    if text.count(m.old) != 1:
        return {"name": m.name, "outcome": "error", "why": f"old text occurs {text.count(m.old)} times"}
    path.write_text(text.replace(m.old, m.new))
    t0 = time.time()
    try:
        proc = subprocess.run([sys.executable, "-m", "pytest", "-x", "-q", "-p", "no:cacheprovider",
                               *m.tests], cwd=tree, env=env, capture_output=True, text=True)
    finally:
        path.write_text(text)
    outcome = {0: "survived", 1: "caught"}.get(proc.returncode, "error")
    tail = [x for x in proc.stdout.splitlines() if x.startswith(("FAILED", "ERROR"))][:3]
    return {"name": m.name, "file": m.file, "tests": list(m.tests), "outcome": outcome,
            "pytest_exit": proc.returncode, "failed": tail, "wall_s": round(time.time() - t0, 1)}


def _baseline(chosen: list, tree: Path, env: dict) -> dict:
    """Every listed test on the unmutated copy: they must pass there, or a "caught" would
    only say the copy breaks them."""
    tests = list(dict.fromkeys(t for m in chosen for t in m.tests))
    t0 = time.time()
    proc = subprocess.run([sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", *tests],
                          cwd=tree, env=env, capture_output=True, text=True)
    return {"pytest_exit": proc.returncode, "tests": tests, "wall_s": round(time.time() - t0, 1),
            "summary": (proc.stdout.strip().splitlines() or [""])[-1]}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--only", default="", help="comma-separated mutation names")
    ap.add_argument("--out", type=Path, default=OUT)
    args = ap.parse_args(argv)
    chosen = [m for m in MUTATIONS if not args.only or m.name in args.only.split(",")]
    if not chosen:
        print(f"error: no mutation named {args.only!r}", file=sys.stderr)
        return 2
    t0, rows = time.time(), []
    with tempfile.TemporaryDirectory(prefix="ballbeam-mutants-") as tmp:
        tree, cache = Path(tmp) / "tree", Path(tmp) / "jax-cache"
        _copy_tree(tree)
        env = dict(os.environ, PYTHONPATH=str(tree),
                   JAX_COMPILATION_CACHE_DIR=str(cache))
        base = _baseline(chosen, tree, env)
        print(f"baseline (no mutation): {base['summary']}", flush=True)
        if base["pytest_exit"] != 0:
            print("error: the listed tests fail without a mutation", file=sys.stderr)
            return 2
        for m in chosen:
            rows.append(_run_one(m, tree, env))
            print(f"{rows[-1]['outcome']:>8}  {m.name}  ({rows[-1].get('wall_s', 0)} s)", flush=True)
    table = _merge(args.out, rows)
    caught = sum(r["outcome"] == "caught" for r in table)
    print(f"this run: caught {sum(r['outcome'] == 'caught' for r in rows)}/{len(rows)}; "
          f"the table: caught {caught}/{len(table)}")
    results.atomic_write_json(args.out, {
        "caught": caught, "total": len(table), "mutations": table, "baseline": base,
        "provenance": results.provenance({"only": args.only, "mutations": [m._asdict() for m in chosen]},
                                         time.time() - t0, command=" ".join(
                                             ["python tests/mutants/run.py", *sys.argv[1:]]))})
    if args.out == OUT:
        _write_docs(table)
    return 0 if all(r["outcome"] == "caught" for r in rows) else 1


def _merge(path: Path, rows: list) -> list:
    """The table in ``path`` with this run's rows in place of theirs (by name, in
    MUTATIONS' order; a row of a mutation no longer listed is dropped). Each row keeps the
    commit its run was at."""
    commit = results.git_commit()
    for r in rows:
        r["git_commit"] = commit
    old = {}
    if path.is_file():
        doc = json.loads(path.read_text())
        old = {r["name"]: {"git_commit": doc["provenance"]["git_commit"], **r}
               for r in doc["mutations"]}
    new = {r["name"]: r for r in rows}
    return [new.get(m.name) or old[m.name] for m in MUTATIONS if m.name in new or m.name in old]


def _write_docs(table: list) -> None:
    """docs/testing.md's block between its mutation markers: the list and the share caught."""
    doc = REPO_ROOT / "docs" / "testing.md"
    start, end = "<!-- mutation:start -->", "<!-- mutation:end -->"
    text = doc.read_text()
    lines = [start, f"From `{OUT.relative_to(REPO_ROOT)}` (`python tests/mutants/run.py`): "
             f"**caught {sum(r['outcome'] == 'caught' for r in table)}/{len(table)}**.", "",
             "| mutation | file: old -> new | tests | outcome | commit |", "|---|---|---|---|---|"]
    listed = {m.name: m for m in MUTATIONS}
    for r in table:
        m, tests = listed[r["name"]], ", ".join(f"`{t}`" for t in r["tests"])
        change = " -> ".join("`" + " ".join(x.split()).replace("|", "\\|") + "`"
                             for x in (m.old, m.new))  # a table cell: | escaped
        lines.append(f"| {r['name']} | `{r['file']}`: {change} | {tests} | {r['outcome']} | "
                     f"{r['git_commit'][:7]} |")
    block = "\n".join(lines + [end])
    results.atomic_write_bytes(doc, (text.split(start)[0] + block + text.split(end)[1]).encode())


if __name__ == "__main__":
    sys.exit(main())
