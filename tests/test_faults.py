"""Kills at any moment: a fault campaign on the smoke preset.

Real process kills (SIGKILL, through the test-only hook ballbeam_mjx/faults.py), one at
every kind of point (KINDS): after a training call, while its TensorBoard events are
written, inside its checkpoint save, during the final evaluation, while an output (the
policy, the table, a figure) is written; random (a fixed seed) only within a kind: which
call, which output. One training takes them in turn, each followed by ``--resume`` (the
next kill hits that resumed process), with one simulated full disk among them; ``make
report`` is killed at each of its outputs in turn (REPORT.md, the noise figure). The
points hit are printed. After every kill every file under the run directory
reads back (JSON, msgpack, PNG, TensorBoard events, every checkpoint) and the file being
written keeps its old bytes; the run that ends is bitwise the uninterrupted run: table
row, policy file, history, events, figures. A second process on a held run directory is
refused with one line naming the holder; a killed holder's lock blocks nothing. The
subprocesses share the session's compilation cache; what they cost is tracing.
"""

from __future__ import annotations

import dataclasses
import errno
import json
import os
import random
import re
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import flax.serialization
import pytest

from ballbeam_mjx import checkpoint, cli, faults, results, runlock, training
from ballbeam_mjx.config import REPO_ROOT, ConfigError, EnvConfig, EvalConfig
from ballbeam_mjx.experiments import presets
from ballbeam_mjx.tensorboard import TensorBoard, read_scalars

SEED = 39  # the campaign's draw of kill points within each kind (printed with them)
KINDS = ("train_call", "tensorboard", "checkpoint_save", "final_eval", "output")
STEPS = 768  # 6 jitted calls of one iteration each, a checkpoint after each
# Every evaluation 4 episodes x 0.5 s.
ARGS = ["train", "--preset", "smoke", "--steps", str(STEPS), "--episodes", "4",
        "--set", "eval.duration_s=0.5"]
ENOSPC = os.strerror(errno.ENOSPC)
TIMINGS = ("wall_s", "train_call_s", "eval_call_s")  # history keys that are wall times
PNG_HEAD, PNG_TAIL = b"\x89PNG\r\n\x1a\n", b"IEND\xaeB`\x82"
TEMP = re.compile(r"\..+\.\d+\.[^.]+\.tmp")  # results.atomic_write_bytes' temporaries


def _cmd(*args: str, fault: str = "") -> tuple[list[str], dict]:
    """A CLI command line and its environment: the session's compilation cache (conftest)
    is inherited, so only the first run compiles; ``fault`` arms the hook."""
    env = dict(os.environ, PYTHONPATH=str(REPO_ROOT))
    env.pop(faults.ENV, None)
    if fault:
        env[faults.ENV] = fault
    return [sys.executable, "-m", "ballbeam_mjx", *args], env


def _run(*args: str, fault: str = "") -> subprocess.CompletedProcess:
    argv, env = _cmd(*args, fault=fault)
    return subprocess.run(argv, cwd=REPO_ROOT, env=env, capture_output=True, text=True,
                          timeout=900)


def _train(run_dir: Path, *extra: str, fault: str = "") -> subprocess.CompletedProcess:
    return _run(*ARGS, "--run-dir", str(run_dir), *extra, fault=fault)


def _ok(proc: subprocess.CompletedProcess) -> str:
    assert proc.returncode == 0, proc.stderr[-3000:]
    return proc.stdout


def _killed(proc: subprocess.CompletedProcess, spec: str) -> Path | None:
    """Assert the hook killed the process at ``spec``; the file it was writing, if any."""
    assert proc.returncode == -signal.SIGKILL, proc.stderr[-3000:]
    point, n = spec.split(":")[:2]
    line = next((x for x in proc.stderr.splitlines() if x.startswith("fault: ")), "")
    assert line.startswith(f"fault: kill at {point} #{n}"), line
    m = re.search(r"\((.*)\)$", line)
    return Path(m.group(1)) if m else None


def _snapshot(root: Path) -> dict:
    """{relative path: bytes} of every file under ``root`` but the lock file and the
    temporaries of killed writes (the next write of their file removes them)."""
    return {str(p.relative_to(root)): p.read_bytes() for p in sorted(root.rglob("*"))
            if p.is_file() and p.name != runlock.LOCK_NAME and not TEMP.fullmatch(p.name)}


def _temps(root: Path) -> list[Path]:
    """Temporaries of interrupted writes: atomic writes' and orbax's (a step's folder)."""
    return sorted(p for p in root.rglob("*") if TEMP.fullmatch(p.name)
                  or ("tmp" in p.name and p.parent.name == "checkpoints"))


def damaged(root: Path) -> list[str]:
    """Every file under ``root`` that does not read back, with why: JSON loads, msgpack
    restores, a PNG has its signature and its end chunk, TensorBoard events parse (every
    record's length and CRCs), every saved checkpoint restores, Markdown decodes. A file
    of any other kind is reported too: nothing goes unchecked. Temporaries are not
    results (nothing reads them): see _temps."""
    bad, temps = [], set(_temps(root))
    for f in sorted(root.rglob("*")):
        rel = f.relative_to(root)
        if not f.is_file() or f.name == runlock.LOCK_NAME or "checkpoints" in rel.parts \
                or any(p in temps for p in (f, *f.parents)):
            continue
        try:
            data = f.read_bytes()
            if f.suffix == ".json":
                json.loads(data)
            elif f.suffix == ".msgpack":
                flax.serialization.msgpack_restore(data)
            elif f.suffix == ".png":
                assert data.startswith(PNG_HEAD) and data.endswith(PNG_TAIL), "truncated PNG"
            elif ".tfevents." in f.name:
                read_scalars(f.parent)
            elif f.suffix == ".md":
                data.decode()
            else:
                raise AssertionError("a file of no known kind")
        except Exception as err:
            bad.append(f"{rel}: {type(err).__name__}: {err}")
    if (root / "checkpoints").is_dir():
        import orbax.checkpoint as ocp
        mngr = checkpoint._manager(root, create=False)
        for step in checkpoint.steps(root):
            try:
                mngr.restore(step, args=ocp.args.Composite(state=ocp.args.StandardRestore(),
                                                           extra=ocp.args.JsonRestore()))
            except Exception as err:
                bad.append(f"checkpoint {step}: {type(err).__name__}: {err}")
    return bad


# ---- the training campaign ---------------------------------------------------------------

def timeline(calls: int, outputs: int) -> tuple[list, list]:
    """Where a kill can land, in the order a run reaches them, (call, order, what): during
    the training (a call, its TensorBoard events, its checkpoint save) and after it (the
    final evaluation, each output file). A kill needs a checkpoint to resume from, so
    none lands in the first call."""
    during = [(c, i, what) for c in range(2, calls + 1)
              for i, what in enumerate(("train_call", "tensorboard", "checkpoint_save"))]
    after = [(calls + 1, 0, "final_eval")] + [(calls + 1, j, "output")
                                               for j in range(1, outputs + 1)]
    return during, after


def draw(rng: random.Random, calls: int, outputs: int) -> list[tuple]:
    """One point of each of KINDS, random only within its kind (the call; which output),
    in run order: each is reached again by the --resume after the kill before it."""
    during, after = timeline(calls, outputs)
    return sorted(rng.choice([e for e in during + after if e[2] == kind]) for kind in KINDS)


def fault_spec(event: tuple, resumed_at: int, calls: int) -> str:
    """The hook's <point>:<n> for ``event`` in a process resumed after ``resumed_at``
    calls: each point counts from 1 in each process; every call writes its events before
    its checkpoint, and the outputs come after the last call's events."""
    call, order, what = event
    if what == "final_eval":
        return "final_eval:1"
    if what == "output":
        return f"write:{calls - resumed_at + order}"
    return f"{'write' if what == 'tensorboard' else what}:{call - resumed_at}"


def _same_run(whole: Path, cut: Path) -> None:
    """The cut run is bitwise the uninterrupted one: its row, policy, history, events and
    figures (provenance and wall times aside)."""
    def row(d):
        r = json.loads((d / "table1.json").read_text())["rows"][0]
        return {k: v for k, v in r.items() if k not in ("provenance", "policy")}

    def history(d):
        h = json.loads((d / "checkpoints" / str(max(checkpoint.steps(d))) / "extra" /
                        "metadata").read_text())["history"]
        return {k: v for k, v in h.items() if k not in TIMINGS}

    assert row(whole) == row(cut)
    assert history(whole) == history(cut)
    assert read_scalars(whole / "tensorboard") == read_scalars(cut / "tensorboard")
    for f in ("rl_full.msgpack", "rl_full_learning_curve.png", "rl_timeseries.png"):
        assert (whole / f).read_bytes() == (cut / f).read_bytes(), f


def _refused_while_running(run_dir: Path, holder: subprocess.Popen, capsys) -> None:
    """A second train --resume on a directory a running training holds: one line naming
    the holder, exit 2, and it is refused before it trains."""
    deadline = time.time() + 300
    lock = run_dir / runlock.LOCK_NAME
    while not (lock.is_file() and lock.read_text().startswith(f"{holder.pid} ")):
        assert holder.poll() is None and time.time() < deadline, "the run never took its lock"
        time.sleep(0.05)
    earlier = capsys.readouterr().out
    assert cli.main([*ARGS, "--run-dir", str(run_dir), "--resume"]) == 2
    err = capsys.readouterr().err.strip()
    print(earlier, end="")  # the campaign's seed and points stay in the test's output
    assert holder.poll() is None, "the holder ended before the check: the check proves nothing"
    assert "\n" not in err and f"in use by process {holder.pid} (" in err, err
    assert "train --preset smoke" in err and "--run-dir" in err, err


def _full_disk(cut: Path) -> None:
    """A resume whose first write (after its first training call, or its policy file)
    finds the disk full: one line, exit 2, and every earlier file as it was."""
    before = _snapshot(cut)
    proc = _train(cut, "--resume", fault="write:1:enospc")
    assert proc.returncode == 2, proc.stderr[-3000:]
    errors = [x for x in proc.stderr.splitlines() if x.startswith("error:")]
    assert len(errors) == 1 and proc.stderr.strip().endswith(errors[0]), proc.stderr[-3000:]
    assert errors[0].startswith("error: cannot write ") and errors[0].endswith(ENOSPC), errors
    assert _snapshot(cut) == before


def _kill(cut: Path, event: tuple, resumed_at: int, calls: int, capsys) -> int:
    """Run (fresh if nothing to resume, else --resume) until the hook kills it at
    ``event``; check what the kill left; return the newest complete checkpoint."""
    spec = fault_spec(event, resumed_at, calls)
    before = _snapshot(cut)
    if resumed_at == 0:  # the fresh run; a second process is refused while it runs
        argv, env = _cmd(*ARGS, "--run-dir", str(cut), "--fresh", fault=spec)
        holder = subprocess.Popen(argv, cwd=REPO_ROOT, env=env, stdout=subprocess.PIPE,
                                  stderr=subprocess.PIPE, text=True)
        _refused_while_running(cut, holder, capsys)
        out, err = holder.communicate(timeout=900)
        proc = subprocess.CompletedProcess(argv, holder.returncode, out, err)
    else:  # the lock the killed process left blocks nothing
        proc = _train(cut, "--resume", fault=spec)
    writing = _killed(proc, spec)
    call, _, what = event
    print(f"fault campaign: hit {what} {event} ({spec}" + (f", {writing.relative_to(cut)})"
                                                           if writing else ")"))
    if what == "tensorboard":  # the write the hook counted is the events file, ...
        assert writing.parent == cut / "tensorboard", writing
    if what == "output":  # ... or a result file of the run directory
        assert writing.parent == cut and ".tfevents." not in writing.name, writing
    newest = max(checkpoint.steps(cut))
    assert newest == (calls if what in ("final_eval", "output") else call - 1), (event, newest)
    if what == "checkpoint_save":  # killed inside the save: its temporary folder is left
        assert any(p.name.startswith(f"{call}.") for p in (cut / "checkpoints").iterdir())
    if what in ("tensorboard", "output"):  # killed mid-write: the old file (or none) stays
        rel = str(writing.relative_to(cut))
        assert _snapshot(cut).get(rel) == before.get(rel), rel
        assert any(t.name.startswith(f".{writing.name}.") for t in _temps(writing.parent))
    return newest


@pytest.mark.heavy
@pytest.mark.timeout(1200)  # 8 training processes: the suite's longest test (docs/testing.md)
def test_fault_campaign_resumes_bitwise_and_leaves_no_damaged_file(tmp_path, capsys,
                                                                    monkeypatch):
    whole, cut = tmp_path / "whole", tmp_path / "cut"
    # The processes share a program cache, as `make train`'s runs do: the first exports
    # its programs, every later one (each kill and resume) reads them back, killed or not.
    monkeypatch.setenv("BALLBEAM_PROGRAM_CACHE_DIR", str(tmp_path / "programs"))
    calls = dataclasses.replace(presets.TRAIN["smoke"], total_env_steps=STEPS).num_calls
    _ok(_train(whole, "--fresh"))
    outputs = [p for p in whole.iterdir() if p.is_file() and p.name != runlock.LOCK_NAME]
    assert damaged(whole) == [] and _temps(whole) == []

    rng = random.Random(SEED)
    events = draw(rng, calls, len(outputs))
    full_disk_after = rng.randint(1, len(events))  # kills, then a full disk
    print(f"fault campaign: seed {SEED}; kill points (call, order, what) {events}; a full "
          f"disk after kill {full_disk_after}")
    hit, bad, resumed_at = [], [], 0
    for i, event in enumerate(events):
        if i == full_disk_after:
            _full_disk(cut)
        resumed_at = _kill(cut, event, resumed_at, calls, capsys)
        hit.append(event[2])
        bad += damaged(cut)
    assert sorted(hit) == sorted(KINDS), hit  # every kind of point, once
    assert list((tmp_path / "programs").glob("*.jaxexport")), "the runs used no program cache"
    if full_disk_after == len(events):
        _full_disk(cut)
    # Without --resume the checkpoints are never overwritten silently (refused at once).
    with pytest.raises(ConfigError, match="--resume"), runlock.hold(cut):
        training.train(EnvConfig(), presets.TRAIN["smoke"], [training.Variant()], EvalConfig(),
                       loop=training.Loop(run_dir=cut))
    out = _ok(_train(cut, "--resume"))
    assert resumed_at == calls or f"[{resumed_at + 1:>4}/{calls}]" in out
    _same_run(whole, cut)

    bad += damaged(cut)
    assert _temps(cut) == [], _temps(cut)  # the resumes removed what the kills left
    print(f"fault campaign: {len(hit)} kills ({', '.join(hit)}) and 1 full disk, each "
          f"followed by --resume; the "
          f"resumed run bitwise equal: 1/1; files left damaged: {len(bad)}")
    assert bad == []

    # TensorBoard: every iteration's loss terms, return, failure rate, e_goal and the
    # monitoring SR once per call, readable back.
    scalars, hist = read_scalars(whole / "tensorboard"), json.loads(
        (whole / "checkpoints" / str(calls) / "extra" / "metadata").read_text())["history"]
    for tag in ("policy_loss", "v_loss", "entropy_loss", "total_loss", "episode_return",
                "failure_rate", "e_goal", "reward_per_step"):
        assert [s for s, _ in scalars[f"run0/{tag}"]] == list(range(1, calls + 1)), tag
    assert len(scalars["run0/monitor_sr"]) == calls
    assert [v for _, v in scalars["run0/reward_per_step"]] == pytest.approx(
        [x[0] for x in hist["reward_per_step"]], rel=1e-6)

    # --fresh removes the earlier run's checkpoints and results before it starts.
    from ballbeam_mjx.experiments.train import clear_run
    (whole / "stale.txt").write_text("kept")  # not ours: left alone
    with pytest.raises(RuntimeError, match="not held"):
        clear_run(whole)  # only under the run's lock
    with runlock.hold(whole):
        clear_run(whole)
    assert sorted(p.name for p in whole.iterdir()) == sorted([runlock.LOCK_NAME, "stale.txt"])


# ---- make report ----------------------------------------------------------------------------

def test_report_killed_at_each_output_keeps_the_old_file(tmp_path):
    """``make report`` killed at its 1st, 2nd, ... write until a run has no write left to
    kill it at (that run completes): so at every output it writes, REPORT.md and the noise
    figure among them, each keeping its old bytes."""
    from ballbeam_mjx.experiments import report
    out = tmp_path / "results"
    out.mkdir()
    for f in [*results.RESULTS_DIR.glob("*.json"), results.RESULTS_DIR / "REPORT.md",
              results.RESULTS_DIR / "noise_sr.png", results.RESULTS_DIR / "gap_ladder.png"]:
        shutil.copy(f, out / f.name)
    (out / "REPORT.md").write_text("the old report\n")
    hit = []
    while True:
        spec = f"write:{len(hit) + 1}"
        before = _snapshot(out)
        proc = _run("report", "--results-dir", str(out), fault=spec)
        if proc.returncode == 0 and "fault: " not in proc.stderr:
            break  # no write #n: every output has been hit
        writing = _killed(proc, spec)
        print(f"make report: hit {spec} ({writing.name})")
        assert (out / writing.name).read_bytes() == before[writing.name]
        assert damaged(out) == []
        hit.append(writing.name)
        assert len(hit) < 20, hit
    assert {"REPORT.md", "noise_sr.png", "gap_ladder.png"} <= set(hit), hit
    assert len(set(hit)) == len(hit), hit
    assert (out / "REPORT.md").read_text() == report.build(out)
    assert damaged(out) == [] and _temps(out) == []


# ---- the parts, in this process -------------------------------------------------------------

def test_lock_nests_and_a_killed_holder_blocks_nothing(tmp_path):
    holder = subprocess.Popen(
        [sys.executable, "-c", "import sys; from ballbeam_mjx import runlock\n"
         "with runlock.hold(sys.argv[1]):\n    print('held', flush=True); sys.stdin.read()",
         str(tmp_path)], cwd=REPO_ROOT, env=dict(os.environ, PYTHONPATH=str(REPO_ROOT)),
        stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
    try:
        assert holder.stdout.readline().strip() == "held"
        with pytest.raises(ConfigError, match=f"in use by process {holder.pid} "):
            with runlock.hold(tmp_path):
                pass
        # A table merge waits for the folder, then says who holds it.
        t0 = time.time()
        with pytest.raises(ConfigError, match="in use by"):
            with runlock.hold(tmp_path, wait_s=0.3, hint="later"):
                pass
        assert time.time() - t0 >= 0.3
    finally:
        holder.kill()
        holder.wait()
    with runlock.hold(tmp_path):  # the kernel released the dead holder's lock
        with runlock.hold(tmp_path):  # and a holder may take it again
            pass
        assert (tmp_path / runlock.LOCK_NAME).read_text().split()[0] == str(os.getpid())


def test_a_failed_write_is_one_line_and_keeps_the_old_file(tmp_path, monkeypatch):
    path = tmp_path / "table1.json"
    results.atomic_write_json(path, {"rows": ["old"]})
    stale = tmp_path / f".{path.name}.{2 ** 22 + 1}.abcdefgh.tmp"  # a PID no process has
    stale.write_bytes(b"half")

    monkeypatch.setattr(os, "fsync", _disk_full)
    with pytest.raises(ConfigError) as err:
        results.atomic_write_json(path, {"rows": ["new"]})
    assert str(err.value) == f"cannot write {path}: {ENOSPC}"
    assert json.loads(path.read_text()) == {"rows": ["old"]}
    assert not stale.exists()  # a dead writer's temporary goes at the next write
    assert sorted(p.name for p in tmp_path.iterdir()) == ["table1.json"]  # and ours too
    with pytest.raises(ConfigError, match="cannot write"):
        results.check_writable([tmp_path / "new"])


def _disk_full(fd):
    raise OSError(errno.ENOSPC, ENOSPC)


def _no_training(*args, **kwargs):
    raise AssertionError("trained although an output folder cannot be written")


def test_unwritable_output_fails_before_training(tmp_path, monkeypatch, capsys):
    run_dir = tmp_path / "run"
    run_dir.mkdir()
    (run_dir / "table1.json").write_text('{"rows": []}')  # an earlier run's result
    monkeypatch.setattr(training, "train", _no_training)
    monkeypatch.setattr(os, "fsync", _disk_full)
    assert cli.main([*ARGS, "--run-dir", str(run_dir), "--fresh"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith(f"error: cannot write {run_dir}"), err
    assert (run_dir / "table1.json").read_text() == '{"rows": []}'  # not cleared


@pytest.mark.parametrize("where", ["below a file", "in /proc"])
def test_unwritable_run_dir_fails_before_training(where, tmp_path, monkeypatch, capsys):
    """Folders not even root can make (CI runs as root, who writes into a read-only one):
    a regular file where the run directory's parent should be, or a folder in /proc."""
    if where == "below a file":
        (tmp_path / "run").write_text("a file, not a folder")
        run_dir = tmp_path / "run" / "sub"
    else:
        run_dir = Path("/proc") / f"ballbeam-run-{os.getpid()}"
    monkeypatch.setattr(training, "train", _no_training)
    assert cli.main([*ARGS, "--run-dir", str(run_dir)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith(f"error: cannot write {run_dir}"), err
    assert not run_dir.exists()


def test_tensorboard_files_are_whole_or_an_error(tmp_path):
    board = TensorBoard(tmp_path, 2)
    metrics = {"policy_loss": [[0.5, 0.25]], "e_goal": [[0.1, 0.1]]}
    board(1, metrics, [50.0], {})
    board(2, metrics, [75.0], {})
    got = read_scalars(tmp_path)
    assert got["run0/policy_loss"] == [(1, 0.5), (2, 0.25), (3, 0.5), (4, 0.25)]
    assert got["run0/monitor_sr"] == [(2, 50.0), (4, 75.0)]
    board(2, metrics, [75.0], {})  # a resumed run rewrites the calls it repeats
    assert read_scalars(tmp_path) == got
    f = sorted(tmp_path.glob("events.out.tfevents.*"))[-1]
    f.write_bytes(f.read_bytes()[:-3])
    with pytest.raises(ValueError, match="truncated"):
        read_scalars(tmp_path)
