"""Bad input ends as one clear line on stderr and a non-zero exit, never a traceback."""

from __future__ import annotations

import os
import subprocess
import sys

import pytest

from ballbeam_mjx.cli import main
from ballbeam_mjx.config import REPO_ROOT


def cli(*args):
    """``python -m ballbeam_mjx ARGS`` as a real process: its exit status and streams."""
    env = dict(os.environ, PYTHONPATH=str(REPO_ROOT))
    return subprocess.run([sys.executable, "-m", "ballbeam_mjx", *args], cwd=REPO_ROOT,
                          capture_output=True, text=True, env=env, timeout=300)


def in_process(capsys, *args) -> tuple[int, str]:
    """``cli.main(ARGS)`` in this process: (exit status, stderr). What ``python -m
    ballbeam_mjx`` does with it (``sys.exit(main())``) is held by the real-process tests
    below; an exception main lets through fails the test here as a traceback would there,
    at a fraction of a process start (about 4 s each)."""
    try:
        rc = main(list(args))
    except SystemExit as exit_:  # argparse's usage errors
        rc = exit_.code
    return rc, capsys.readouterr().err


@pytest.mark.parametrize("args,needle", [
    (["train", "--obs", "bogus"], "invalid choice"),
    (["train", "--v-max", "-0.1"], "v_max must be a positive number"),
    (["train", "--v-max", "fast"], "invalid cap"),
    (["train", "--goal", "1.5"], "p_g must lie on the beam"),
    (["eval", "--mjcf", "/nonexistent/model.xml"], "no MJCF file"),
    (["train", "--set", "physics.ball_mass=-1"], "physics.ball_mass must be a positive"),
    (["train", "--set", "task.bogus=1"], "unknown option"),
    (["train", "--set", "task.obs=rgb"], "task.obs must be one of"),
    (["train", "--set", "task.obs_mode=rgb"], "unknown option"),  # the name before task.obs
    (["train", "--preset", "huge"], "unknown preset"),
    (["eval", "--pid-gains", "/nonexistent/gains.json"], "no PID gains file"),
    (["train", "--preset", "smoke", "--resume", "--run-dir", "/nonexistent/run"], "no checkpoint"),
    (["bench", "--preset", "cpu", "--solve-only", "--no-solve"], "exclude each other"),
    (["train", "--stop-sr", "150"], "invalid SR"),
    (["bench", "--preset", "gpu", "--solve-only", "--eval-only"], "at most one of"),
    (["bench", "--overlap-compile", "maybe"], "invalid choice"),
    (["frobnicate"], "invalid choice"),
])
def test_bad_input_is_one_line_and_nonzero(args, needle, capsys):
    rc, err = in_process(capsys, *args)
    assert rc != 0
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    assert needle in lines[0], lines[0]


def test_bad_input_from_a_real_process_is_one_line_and_exit_2():
    r = cli("train", "--set", "physics.ball_mass=-1")
    assert r.returncode == 2
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: physics.ball_mass must be a positive"), r.stderr


def test_corrupt_pid_gains(tmp_path, capsys):
    bad = tmp_path / "gains.json"
    bad.write_text("{not json")
    rc, err = in_process(capsys, "eval", "--pid-gains", str(bad))
    assert rc == 2 and "corrupt PID gains file" in err


def test_help_lists_commands():
    r = cli("--help")
    assert r.returncode == 0
    for c in ("train", "eval", "tune-pid", "bench"):
        assert c in r.stdout


def test_deterministic_mode_sets_the_xla_flag_once(monkeypatch):
    from ballbeam_mjx import cli
    monkeypatch.setenv("XLA_FLAGS", "--xla_foo=1")
    cli.deterministic_mode()
    cli.deterministic_mode()
    import os
    assert os.environ["XLA_FLAGS"] == f"--xla_foo=1 {cli.DETERMINISTIC_FLAG}"
    assert cli.build_parser().parse_args(["train", "--deterministic"]).deterministic


def test_an_optional_switch_left_at_none_takes_true_false_or_none():
    """--set on a field whose default is None (physics.unroll_substeps, physics.small_linalg)."""
    from ballbeam_mjx.config import ConfigError, EnvConfig, apply_overrides, parse_overrides
    for text, want in (("true", True), ("false", False), ("none", None)):
        cfg = apply_overrides(EnvConfig(), parse_overrides([f"physics.small_linalg={text}"]))
        assert cfg.physics.small_linalg is want
    with pytest.raises(ConfigError, match="physics.unroll_substeps"):
        apply_overrides(EnvConfig(), parse_overrides(["physics.unroll_substeps=[1]"]))
