"""``paper``: the skip rule, the record over two calls, a failing phase. Fake phases (tiny
Python children that write JSON like the real commands do) stand in for the training."""

from __future__ import annotations

import dataclasses
import json
import os
import shlex
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from ballbeam_mjx import results
from ballbeam_mjx.config import REPO_ROOT, ConfigError, EvalConfig
from ballbeam_mjx.experiments import paper

COMMIT = "c0ffee" * 6 + "abcd"

# A fake phase: merges row NAME (provenance from the environment, as results.provenance
# reads it) into TABLE, writes a gains-like file, logs its name; fails while FAIL exists.
WRITER = """
import json, os, sys
table, name, gains, log, fail = sys.argv[1:6]
open(log, "a").write(name + "\\n")
if os.path.exists(fail):
    sys.exit(3)
prov = {"git_commit": os.environ["BALLBEAM_GIT_COMMIT"], "command": os.environ["BALLBEAM_COMMAND"]}
try:
    rows = json.load(open(table))["rows"]
except OSError:
    rows = []
rows = [r for r in rows if r["name"] != name] + [{"name": name, "provenance": prov}]
json.dump({"rows": rows, "provenance": prov}, open(table, "w"))
json.dump({"provenance": prov}, open(gains, "w"))
"""


def fake_phases(tmp: Path):
    def phase(name, after=(), outputs=True):
        argv = (sys.executable, "-c", WRITER, str(tmp / "table.json"), name,
                str(tmp / f"gains_{name}.json"), str(tmp / "log.txt"), str(tmp / f"fail_{name}"))
        outs = (paper.Output(tmp / "table.json", lambda: [name]),
                paper.Output(tmp / f"gains_{name}.json")) if outputs else ()
        return paper.Phase(name, argv, outs, after)
    # b reads a's results; c (like report) has no result file and follows every phase
    return (phase("a"), phase("b", after=("a",)), phase("c", after=("*",), outputs=False))


def call(tmp, phases, commit=COMMIT, **kw):
    return paper.run(phases, commit, "cpu:test", tmp / "paper_test.json", "make paper",
                     log=lambda *_: None, **kw)


def ran(tmp) -> list[str]:
    log = tmp / "log.txt"
    names = log.read_text().split() if log.exists() else []
    log.unlink(missing_ok=True)
    return names


def restamp(path: Path, name: str, **prov):
    doc = json.loads(path.read_text())
    for r in doc["rows"]:
        if r["name"] == name:
            r["provenance"].update(prov)
    path.write_text(json.dumps(doc))


def test_skip_rule(tmp_path):
    phases = fake_phases(tmp_path)
    call(tmp_path, phases)
    assert ran(tmp_path) == ["a", "b", "c"]
    call(tmp_path, phases)  # every result carries the commit: nothing runs
    assert ran(tmp_path) == []
    # b's row from another commit: b runs, then c (it follows every phase); a stays
    restamp(tmp_path / "table.json", "b", git_commit="0" * 40)
    call(tmp_path, phases)
    assert ran(tmp_path) == ["b", "c"]
    # a's row at this commit but by another command (a single target): a, then what reads it
    restamp(tmp_path / "table.json", "a", command="make tune-pid")
    call(tmp_path, phases)
    assert ran(tmp_path) == ["a", "b", "c"]
    call(tmp_path, phases, force=True, only="b")
    assert ran(tmp_path) == ["b"]
    call(tmp_path, phases)  # b reran after c: c follows it again
    assert ran(tmp_path) == ["c"]
    call(tmp_path, phases, commit=COMMIT + "+dirty")  # a dirty tree skips nothing
    assert ran(tmp_path) == ["a", "b", "c"]


def test_record_merges_two_calls(tmp_path):
    phases = fake_phases(tmp_path)
    (tmp_path / "fail_b").touch()
    with pytest.raises(ConfigError, match="phase b failed"):
        call(tmp_path, phases)  # a runs, b fails: the call stops there
    first = json.loads((tmp_path / "paper_test.json").read_text())
    assert {n: p["status"] for n, p in first["phases"].items()} == {"a": "ran", "b": "failed"}
    (tmp_path / "fail_b").unlink()
    rec = call(tmp_path, phases)
    assert rec == json.loads((tmp_path / "paper_test.json").read_text())
    assert rec["commit"] == COMMIT and len(rec["calls"]) == 2
    assert {n: p["status"] for n, p in rec["phases"].items()} == {"a": "ran", "b": "ran", "c": "ran"}
    assert [a["status"] for a in rec["phases"]["a"]["attempts"]] == ["ran", "skipped"]
    assert [a["status"] for a in rec["phases"]["b"]["attempts"]] == ["failed", "ran"]
    attempts = [a["wall_s"] for p in rec["phases"].values() for a in p["attempts"]]
    assert rec["phases"]["a"]["wall_s"] == pytest.approx(first["phases"]["a"]["wall_s"], abs=0.05)
    assert first["phases"]["a"]["wall_s"] > 0
    assert rec["total_wall_s"] == pytest.approx(sum(attempts), abs=0.05)
    assert rec["total_wall_s"] > first["total_wall_s"]
    ran(tmp_path)
    other = call(tmp_path, phases, commit="1" * 40)  # another commit starts a new record
    assert len(other["calls"]) == 1 and ran(tmp_path) == ["a", "b", "c"]


def test_records_grown_from_one_merge_into_one(tmp_path):
    phases = fake_phases(tmp_path)
    call(tmp_path, phases, only="a")
    first = (tmp_path / "paper_test.json").read_text()
    call(tmp_path, phases, only="b")  # one copy of the record goes on with b ...
    with_b = json.loads((tmp_path / "paper_test.json").read_text())
    (tmp_path / "paper_test.json").write_text(first)
    call(tmp_path, phases, only="c")  # ... and the other, later, with c
    with_c = json.loads((tmp_path / "paper_test.json").read_text())
    with_b["calls"][1]["started"] = "2000-01-01T00:00:00+00:00"  # b's call came first
    merged = paper.merge_records(with_b, with_c)
    assert [c["call"] for c in merged["calls"]] == [1, 2, 3]
    assert [c["command"] for c in merged["calls"]] == ["make paper"] * 3
    assert {n: [a["call"] for a in p["attempts"]] for n, p in merged["phases"].items()} == {
        "a": [1], "b": [2], "c": [3]}
    assert merged["total_wall_s"] == pytest.approx(
        sum(p["wall_s"] for p in with_c["phases"].values()) + with_b["phases"]["b"]["wall_s"],
        abs=0.05)
    with pytest.raises(ConfigError, match="merge the other way round"):
        paper.merge_records(with_c, with_b)
    with pytest.raises(ConfigError, match="different commits"):
        paper.merge_records(with_b, dict(with_c, commit="1" * 40))


def test_failing_phase_one_line_nonzero(tmp_path, monkeypatch, capsys):
    from ballbeam_mjx import cli
    bad = paper.Phase("bad", (sys.executable, "-c", "import sys; print('boom', file=sys.stderr); sys.exit(3)"))
    never = paper.Phase("after", (sys.executable, "-c", f"open({str(tmp_path / 'x')!r}, 'w')"))
    monkeypatch.setitem(paper.PHASES, "cpu", (bad, never))
    monkeypatch.setattr(paper, "probe_device", lambda: ("cpu", "cpu:test"))
    monkeypatch.setattr(paper, "RECORD_DIR", tmp_path)
    monkeypatch.setenv("BALLBEAM_GIT_COMMIT", COMMIT)
    assert cli.main(["paper", "--device", "cpu"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("error: paper: phase bad failed (exit status 3)")
    assert not (tmp_path / "x").exists()
    rec = json.loads((tmp_path / "paper_cpu.json").read_text())
    assert rec["phases"]["bad"]["status"] == "failed" and "after" not in rec["phases"]
    assert cli.main(["paper", "--device", "cpu", "--only", "nope"]) == 2
    assert "unknown phase" in capsys.readouterr().err
    assert cli.main(["paper", "--device", "cpu", "--time-limit-s", "0"]) == 2
    assert "--time-limit-s must be positive" in capsys.readouterr().err
    assert cli.main(["paper", "--device", "cpu", "--jobs", "0"]) == 2
    assert "--jobs must be at least 1" in capsys.readouterr().err
    monkeypatch.setattr(paper, "probe_device", lambda: ("cpu", "cpu:cpu x1"))
    assert cli.main(["paper", "--device", "gpu"]) == 2
    assert "needs a GPU" in capsys.readouterr().err


def test_phase_lists_parse_and_depend_backwards():
    """Every phase is a command line the real CLI accepts, in the documented order, and
    depends on earlier phases only."""
    from ballbeam_mjx import cli
    parser = cli.build_parser()
    assert [p.name for p in paper.PHASES["gpu"]] == [
        "tune-pid", "tune-pid-hand", "tune-pid-cmaes", "lqr", "train", "brax-ppo", "sensing",
        "robustness", "ablation", "obs", "report"]
    assert [p.name for p in paper.PHASES["cpu"]] == ["sim2sim", "eval", "report"]
    for phases in paper.PHASES.values():
        for i, p in enumerate(phases):
            assert p.argv[:3] == (sys.executable, "-m", "ballbeam_mjx")
            parser.parse_args(list(p.argv[3:]))
            assert set(p.after) <= {q.name for q in phases[:i]} | {"*"}
            for o in p.outputs:
                assert o.rows in (None, paper.ALL_ROWS) or all(
                    isinstance(n, (str, results.RowKey)) for n in o.rows())


def _make_runs(target: str) -> tuple[str, list[str], str]:
    """(interpreter, ballbeam_mjx arguments, BALLBEAM_COMMAND) of ``make TARGET`` with no
    ARGS, from ``make -n`` (install taken as done; no outer make's flags or variables)."""
    env = {k: v for k, v in os.environ.items()
           if k not in ("MAKEFLAGS", "MFLAGS", "MAKELEVEL", "MAKEOVERRIDES", "ARGS", "H")}
    out = subprocess.run(["make", "-n", "--no-print-directory", "-o", ".venv/.installed",
                          target, "ARGS="], cwd=REPO_ROOT, env=env, capture_output=True,
                         text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    (line,) = [ln for ln in out.stdout.splitlines() if "-m ballbeam_mjx" in ln]
    words = shlex.split(line)
    at = words.index("-m")
    assert words[at + 1] == "ballbeam_mjx" and at == 2 and words[0].startswith("BALLBEAM_COMMAND=")
    return words[1], words[at + 2:], words[0].split("=", 1)[1]


@pytest.mark.skipif(shutil.which("make") is None, reason="no make")
def test_every_phase_runs_its_make_target_command():
    """One command table: each phase's command line is what its make target runs (the
    Makefile's twin macro, printed by make -n), a GPU phase's target is a -gpu one (python3
    on the GPU machine), a CPU phase's one of the .venv's python."""
    for device, phases in paper.PHASES.items():
        for p in phases:
            python, args, command = _make_runs(p.target)
            assert tuple(args) == p.argv[3:], f"{device} phase {p.name} vs make {p.target}"
            assert command.split()[:2] == ["make", p.target]
            assert p.target.endswith("-gpu") == (device == "gpu"), p.target
            assert python == ("python3" if device == "gpu" else ".venv/bin/python")


def test_shared_table_rows_checked_per_row(tmp_path):
    """Through results.write_table: tune-pid's rows of table1.json still count as done
    after train merged its row (the file's provenance is then train's), and stop counting
    when another command rewrote one of them."""
    ev = EvalConfig(episodes=2)
    metrics = {k: 1.0 for k in results.METRIC_KEYS}
    by_name = {p.name: p for p in paper.PHASES["gpu"]}
    tune, train = by_name["tune-pid"], by_name["train"]
    table = dataclasses.replace(tune.outputs[1], path=tmp_path / "table1.json")
    rl = dataclasses.replace(train.outputs[0], path=tmp_path / "table1.json")

    def write(keys, command, commit=COMMIT):
        rows = [results.key_row(k, [0], [metrics]) for k in keys]
        results.write_table(table.path, "table1", rows, ev, 0.5,
                            {"git_commit": commit, "command": command})

    write(table.rows(), "make paper-gpu (phase tune-pid)")
    write(rl.rows(), "make paper-gpu (phase train)")
    assert paper.carries(table, "tune-pid", COMMIT) and paper.carries(rl, "train", COMMIT)
    assert not paper.carries(table, "tune-pid", "1" * 40)
    write(table.rows()[:1], "make paper-gpu (phase tune-pid-cmaes)")  # CMA-ES's gains adopted
    assert paper.carries(table, "tune-pid", COMMIT)  # tune-pid stays done
    write(table.rows()[:1], "make tune-pid")
    assert not paper.carries(table, "tune-pid", COMMIT) and paper.carries(rl, "train", COMMIT)


def test_every_reader_of_the_pid_gains_follows_cmaes():
    """CMA-ES may replace Table I's PID gains: each phase that reads them (LQR's
    identification, robustness, sensing, RL-PID's start) runs after it, so that a new
    adoption makes them run again."""
    phases = {p.name: p for p in paper.PHASES["gpu"]}
    for name in ("lqr", "sensing", "robustness", "ablation"):
        assert set(paper.PID_GAINS) <= set(phases[name].after), name
    assert {"tune-pid", "tune-pid-hand"} <= set(phases["tune-pid-cmaes"].after)


CUT_OFF = """
import sys
from pathlib import Path
from ballbeam_mjx.config import ConfigError
from ballbeam_mjx.experiments import paper
tmp, jobs = Path(sys.argv[1]), int(sys.argv[2])
def slow(name):
    return paper.Phase(name, (sys.executable, "-c", "import sys, time; open(sys.argv[1], 'w')"
                                                   ".close(); time.sleep(60)",
                              str(tmp / f"{name}.started")))
quick = paper.Phase("quick", (sys.executable, "-c", "pass"))
try:
    paper.run((quick, slow("slow"), slow("slow2"))[:1 + jobs], "c" * 40, "cpu:test",
              tmp / "paper_test.json", "make paper", jobs=jobs)
except ConfigError as err:
    print(f"error: {err}", file=sys.stderr)
    sys.exit(2)
"""


@pytest.mark.parametrize("jobs", [1, 2])
def test_cut_off_call_keeps_its_record(tmp_path, jobs):
    """SIGTERM to the process group (what run.sh's timeout sends) mid-phase: the child
    ends, the record keeps the finished phase and the cut-off attempt, one line says so.
    Side by side, every phase running is cut off and on record."""
    import os
    import signal
    import subprocess
    import time
    proc = subprocess.Popen([sys.executable, "-c", CUT_OFF, str(tmp_path), str(jobs)],
                            cwd=paper.REPO_ROOT, stderr=subprocess.PIPE, text=True,
                            start_new_session=True)
    record = tmp_path / "paper_test.json"
    slow = ["slow", "slow2"][:jobs]
    started = [tmp_path / f"{name}.started" for name in slow]
    deadline = time.time() + 60
    while not all(f.exists() for f in started) and proc.poll() is None and time.time() < deadline:
        time.sleep(0.05)  # polls for the slow phases' own markers: they have started
    assert all(f.exists() for f in started) and proc.poll() is None, "a slow phase never started"
    assert '"quick"' in record.read_text()  # the finished phase is on record before the cut
    os.killpg(proc.pid, signal.SIGTERM)
    err = proc.communicate(timeout=60)[1].strip().splitlines()
    assert proc.returncode == 2
    assert err[-1].startswith("error: paper: phase slow failed (cut off by SIGTERM)")
    rec = json.loads(record.read_text())
    assert rec["phases"]["quick"]["status"] == "ran"
    for name in slow:
        assert rec["phases"][name]["status"] == "failed" and rec["phases"][name]["wall_s"] > 0
    assert rec["calls"][0]["outcome"].startswith("paper: phase slow failed")


def test_ctrl_c_mid_phase_is_one_line_naming_it(tmp_path):
    """Ctrl-C (SIGINT to paper alone) while a phase runs: the child is stopped, the
    attempt is on record, and the one-line error says what cut it off."""
    import signal
    import subprocess
    import time
    proc = subprocess.Popen([sys.executable, "-c", CUT_OFF, str(tmp_path), "1"],
                            cwd=paper.REPO_ROOT, stderr=subprocess.PIPE, text=True,
                            start_new_session=True)
    deadline = time.time() + 60
    while not (tmp_path / "slow.started").exists() and time.time() < deadline:
        time.sleep(0.05)
    os.kill(proc.pid, signal.SIGINT)
    err = proc.communicate(timeout=60)[1].strip().splitlines()
    assert proc.returncode == 2
    assert err[-1].startswith("error: paper: phase slow failed (cut off by Ctrl-C)")
    rec = json.loads((tmp_path / "paper_test.json").read_text())
    assert rec["phases"]["slow"]["status"] == "failed"


def ran_once_slow(tmp: Path, phases, slow: str) -> Path:
    """Every phase run once at COMMIT, the record then saying ``slow`` took 1000 s."""
    call(tmp, phases)
    record = tmp / "paper_test.json"
    doc = json.loads(record.read_text())
    doc["phases"][slow]["attempts"][-1]["wall_s"] = 1000.0
    record.write_text(json.dumps(doc))
    ran(tmp)
    return record


def test_time_limit_stops_before_a_phase_that_would_not_fit(tmp_path):
    """--time-limit-s: a phase starts only when its last recorded time fits in what is left
    (from this device's record, kept over a new commit, else another device's record)."""
    phases = fake_phases(tmp_path)
    record = ran_once_slow(tmp_path, phases, "b")
    new = "2" * 40
    with pytest.raises(ConfigError, match=r"stopped before phase b \(it took 1000 s"):
        call(tmp_path, phases, commit=new, time_limit_s=100)
    assert ran(tmp_path) == ["a"]
    rec = json.loads(record.read_text())
    assert rec["commit"] == new and "b" not in rec["phases"]
    assert rec["previous_wall_s"]["b"] == 1000.0
    assert rec["calls"][0]["outcome"].startswith("paper: stopped before phase b")
    rec = call(tmp_path, phases, commit=new, time_limit_s=2000)  # it fits: the rest runs
    assert ran(tmp_path) == ["b", "c"] and len(rec["calls"]) == 2
    # a first run on another device plans with this one's times
    with pytest.raises(ConfigError, match="stopped before phase a"):
        paper.run(phases, new, "cpu:other", tmp_path / "paper_other.json", "make paper",
                  time_limit_s=1e-3, log=lambda *_: None)
    assert ran(tmp_path) == []
    # a phase no record has timed runs
    assert paper.expected_walls({"phases": {}}, tmp_path / "sub" / "paper_x.json") == {}


def test_time_limit_plans_with_an_attempt_cut_off_after_the_last_run(tmp_path):
    """A phase that failed at this commit after running longer than its last finished run
    (as one cut off by a machine's limit does) is planned with the failed attempt's time:
    it is not started again only to be cut off. Its next finished run is what counts then."""
    phases = fake_phases(tmp_path)
    call(tmp_path, phases)  # every phase ran at COMMIT
    new, fail = "4" * 40, tmp_path / "fail_b"
    fail.touch()
    with pytest.raises(ConfigError, match="phase b failed"):
        call(tmp_path, phases, commit=new)
    fail.unlink()
    record = tmp_path / "paper_test.json"
    doc = json.loads(record.read_text())
    doc["phases"]["b"]["attempts"][-1]["wall_s"] = 1000.0  # as long as the cut-off ran
    record.write_text(json.dumps(doc))
    ran(tmp_path)
    assert paper.last_walls(doc)["b"] == 1000.0 > doc["previous_wall_s"]["b"]
    with pytest.raises(ConfigError, match=r"stopped before phase b \(it took 1000 s"):
        call(tmp_path, phases, commit=new, time_limit_s=100)
    assert ran(tmp_path) == []  # a is done at the new commit; b and c (after b) wait
    call(tmp_path, phases, commit=new, time_limit_s=2000)
    assert ran(tmp_path) == ["b", "c"]
    assert paper.last_walls(json.loads(record.read_text()))["b"] < 1000.0


def test_time_limit_runs_later_phases_that_fit(tmp_path):
    """A phase that would not fit is left for the next call, with every phase that reads
    its results; a later phase that does not read them and fits still runs, and the call
    ends non-zero naming what is left."""
    a, b, c = fake_phases(tmp_path)
    d = dataclasses.replace(a, name="d", outputs=(),
                            argv=a.argv[:4] + ("d", str(tmp_path / "gains_d.json")) + a.argv[6:])
    phases = (a, b, d, c)
    ran_once_slow(tmp_path, phases, "a")
    new = "3" * 40
    with pytest.raises(ConfigError, match=r"stopped before phase a \(it took 1000 s.*"
                                          r"also left: b, c;"):
        call(tmp_path, phases, commit=new, time_limit_s=100)
    assert ran(tmp_path) == ["d"]  # b reads a's results and c every phase's: not started
    rec = call(tmp_path, phases, commit=new, time_limit_s=5000)
    assert ran(tmp_path) == ["a", "b", "c"]  # d, done at this commit, is skipped
    assert rec["calls"][-1]["outcome"] == "done"


# A side-by-side fake phase: writes TMP/NAME.started, waits up to WAIT_S for each phase
# named in PARTNERS to have started and for each in AFTER to have ended (exit 4 when one
# has not), sleeps HOLD_S, logs the GPU-allocator variable it was given, exits CODE after
# writing TMP/NAME.ended.
BESIDE = """
import os, sys, time
from pathlib import Path
tmp, name, partners, after, wait_s, hold_s, code = sys.argv[1:8]
tmp = Path(tmp)
(tmp / f"{name}.started").touch()
need = [tmp / f"{p}.started" for p in partners.split(",") if p]
need += [tmp / f"{p}.ended" for p in after.split(",") if p]
deadline = time.time() + float(wait_s)
while not all(p.exists() for p in need):
    if time.time() > deadline:
        print(name, "waited in vain for", [p.name for p in need if not p.exists()])
        sys.exit(4)
    time.sleep(0.02)
time.sleep(float(hold_s))
print(name, "allocator", os.environ.get("XLA_PYTHON_CLIENT_PREALLOCATE"))
(tmp / f"{name}.ended").touch()
sys.exit(int(code))
"""


def beside(tmp: Path, name: str, partners=(), after=(), wait_s=20.0, hold_s=0.0, code=0):
    argv = (sys.executable, "-c", BESIDE, str(tmp), name, ",".join(partners), ",".join(after),
            str(wait_s), str(hold_s), str(code))
    return paper.Phase(name, argv, after=tuple(after))


def test_jobs_run_phases_side_by_side_after_what_they_read(tmp_path):
    """--jobs 2: x and y run at once (each waits for the other to have started), z reads
    x's results and starts only when x has ended; each child allocates GPU memory as it
    goes, and the log tells the phases' lines apart. One after another, the same x waits
    for y in vain: the test has the power to see the difference."""
    phases = (beside(tmp_path, "x", partners=("y",), hold_s=0.3),
              beside(tmp_path, "y", partners=("x",)),
              beside(tmp_path, "z", after=("x",), wait_s=0.0))
    lines = []
    rec = paper.run(phases, COMMIT, "cpu:test", tmp_path / "paper_test.json", "make paper",
                    jobs=2, log=lines.append)
    assert {n: p["status"] for n, p in rec["phases"].items()} == {"x": "ran", "y": "ran",
                                                                  "z": "ran"}
    assert rec["calls"][0]["jobs"] == 2 and rec["calls"][0]["outcome"] == "done"
    assert "x | x allocator false" in lines and "z | z allocator false" in lines
    for f in tmp_path.glob("*.started"):
        f.unlink()
    with pytest.raises(ConfigError, match=r"phase x failed \(exit status 4\)"):
        paper.run((beside(tmp_path, "x", partners=("y",), wait_s=0.5),) + phases[1:],
                  COMMIT, "cpu:test", tmp_path / "paper_1.json", "make paper",
                  log=lambda *_: None)
    assert not (tmp_path / "y.started").exists()  # a failure ends a call one after another


def test_jobs_a_failure_lets_the_running_phases_end_and_starts_no_more(tmp_path):
    """Side by side, a failed phase ends the call with its one-line error once the phase
    running beside it has ended (its result on record); no phase starts after the failure,
    whether it reads the failed one's results or not."""
    phases = (beside(tmp_path, "x", partners=("y",), code=3),
              beside(tmp_path, "y", partners=("x",), hold_s=0.5),
              beside(tmp_path, "z", after=("x",)),
              beside(tmp_path, "w"))
    with pytest.raises(ConfigError, match=r"^paper: phase x failed \(exit status 3\)"):
        call(tmp_path, phases, jobs=2)
    rec = json.loads((tmp_path / "paper_test.json").read_text())
    assert {n: p["status"] for n, p in rec["phases"].items()} == {"x": "failed", "y": "ran"}
    assert not (tmp_path / "z.started").exists() and not (tmp_path / "w.started").exists()
    assert rec["calls"][0]["outcome"].startswith("paper: phase x failed")


def test_longest_chain_follows_what_each_phase_reads():
    """The chain ends at the phase that ends last when each starts once its inputs have
    ended: a (1 s) -> b (2 s) is 3 s, c alone 5 s, and d, reading every phase before it,
    follows the longest of them; a phase with no time counts 0."""
    a, b, c, d = (paper.Phase("a", ()), paper.Phase("b", (), after=("a",)), paper.Phase("c", ()),
                  paper.Phase("d", (), after=("*",)))
    assert paper.longest_chain((a, b, c, d), {"a": 1.0, "b": 2.0, "c": 5.0, "d": 1.0}) == (
        6.0, ["c", "d"])
    assert paper.longest_chain((a, b, c, d), {"a": 1.0, "b": 7.0, "c": 5.0}) == (
        8.0, ["a", "b", "d"])


def test_code_commit_ignores_tests_and_docs(tmp_path, monkeypatch):
    """The code's commit (the skip rule's C) stays over a commit that changes only the
    tests, the docs or the outputs, and moves with one that changes the package."""
    monkeypatch.delenv("BALLBEAM_GIT_COMMIT", raising=False)
    git = lambda *a: subprocess.run(["git", *a], cwd=tmp_path, check=True, capture_output=True,
                                    text=True).stdout.strip()
    git("init", "-q")
    git("config", "user.email", "t@t"), git("config", "user.name", "t")
    for rel in ("ballbeam_mjx/a.py", "tests/test_a.py", "docs/a.md", "experiments/results/t.json"):
        (tmp_path / rel).parent.mkdir(parents=True, exist_ok=True)
        (tmp_path / rel).write_text("0\n")
    git("add", "."), git("commit", "-qm", "code")
    code = git("rev-parse", "HEAD")
    for rel in ("tests/test_a.py", "docs/a.md", "experiments/results/t.json"):
        (tmp_path / rel).write_text("1\n")
        git("commit", "-qam", rel)
        assert paper.code_commit(tmp_path) == code
    (tmp_path / "tests/test_a.py").write_text("2\n")
    assert paper.code_commit(tmp_path) == code  # an uncommitted test change: still clean
    (tmp_path / "ballbeam_mjx/a.py").write_text("1\n")
    assert paper.code_commit(tmp_path) == code + "+dirty"
    git("commit", "-qam", "package")
    assert paper.code_commit(tmp_path) == git("rev-parse", "HEAD")


def test_run_sh_packs_what_the_gpu_machine_returns(tmp_path):
    """run.sh's pack comes back whole: parts no larger than PART_MIB (15 MiB by default, as
    the machine returns files of at most 16) that unpack to every file the target wrote, an
    incompressible one larger than a part among them (Table II's policies outgrow one)."""
    repo, out = tmp_path / "repo", tmp_path / "out"
    (repo / "experiments" / "device").mkdir(parents=True)
    out.mkdir()
    shutil.copy(REPO_ROOT / "experiments" / "device" / "run.sh", repo / "experiments" / "device")
    (repo / "experiments" / "device" / "setup.sh").write_text(":\n")  # no wheels to install here
    (repo / "requirements-gpu.lock").write_text("jax==0\n")
    (repo / "Makefile").write_text(
        "write:\n\thead -c 1500000 /dev/urandom > experiments/big.bin\n\techo 1 > experiments/small.json\n")
    done = subprocess.run(["bash", "experiments/device/run.sh", "write"], cwd=repo,
                          env=dict(os.environ, OUT=str(out), PART_MIB="1"), capture_output=True, text=True)
    assert done.returncode == 0, done.stderr
    parts = sorted(out.iterdir())
    assert len(parts) == 2 and all(p.stat().st_size <= 2**20 for p in parts)
    back = tmp_path / "back"
    back.mkdir()
    subprocess.run(f"cat {' '.join(shlex.quote(str(p)) for p in parts)} | tar -xz -C {back}",
                   shell=True, check=True)
    for name in ("experiments/big.bin", "experiments/small.json", "requirements-gpu.lock"):
        assert (back / name).read_bytes() == (repo / name).read_bytes(), name
