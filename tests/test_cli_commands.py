"""Bad input on the commands run less often (tune-pid, lqr, ablation, brax-ppo, report,
sim2sim, noise-diagnosis): one line on stderr and exit status 2, through cli.main in this
process, before any search or training starts (each case returns within seconds)."""

from __future__ import annotations

import pytest

from test_cli import in_process  # cli.main in this process: (exit status, stderr)

MISSING = "/nonexistent-ballbeam/p.msgpack"


@pytest.mark.parametrize("args,needle", [
    (["tune-pid", "--preset", "huge"], "unknown preset"),
    (["lqr", "--preset", "huge"], "unknown preset"),
    (["ablation", "--preset", "huge"], "unknown preset"),
    (["ablation", "--preset", "smoke", "--hypothesis", "H4"], "unknown hypothesis"),
    (["ablation", "--preset", "smoke", "--steps", "0"], "train.total_env_steps must be >= 1"),
    (["brax-ppo", "--preset", "huge"], "unknown preset"),
    (["report", "--results-dir", "/nonexistent-ballbeam/results"], "holds no result table"),
    (["sim2sim", "--policy", MISSING], "no policy at"),
    (["sim2sim", "--rl-seeds", "0"], "--rl-seeds must be >= 1"),
    (["noise-diagnosis", "--policy", MISSING], "no policy at"),
])
def test_bad_input_is_one_line_and_exit_2(args, needle, capsys, tmp_path):
    rc, err = in_process(capsys, *args)
    lines = err.strip().splitlines()
    assert rc == 2 and len(lines) == 1, err
    assert lines[0].startswith("error: ") and needle in lines[0], lines[0]


def test_report_on_an_empty_folder_writes_nothing(tmp_path, capsys):
    rc, err = in_process(capsys, "report", "--results-dir", str(tmp_path))
    assert rc == 2 and "holds no result table" in err
    assert not list(tmp_path.iterdir())
