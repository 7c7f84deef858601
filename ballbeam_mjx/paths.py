"""Where the repository's files are: every committed file a job reads or writes by
default, and the folder of uncommitted runs, named once. Modules keep their own short
names for the ones they use (``results.RESULTS_DIR``, ``pid_search.GAINS_PATH``, ...),
each an alias of one of these."""

from __future__ import annotations

from pathlib import Path

REPO_ROOT = Path(__file__).resolve().parent.parent
DEFAULT_MJCF = REPO_ROOT / "assets" / "mjcf" / "drone_ballbeam.xml"  # the model

RESULTS_DIR = REPO_ROOT / "experiments" / "results"  # the committed tables and figures
POLICY_DIR = RESULTS_DIR / "policies"  # the committed policy files behind the RL rows
RL_POLICY = POLICY_DIR / "rl_full.msgpack"  # Table I's full-observation RL row
CONFIGS_DIR = REPO_ROOT / "experiments" / "configs"  # the committed designs (gains, models)
PID_GAINS = CONFIGS_DIR / "pid_gains.json"  # the searched PID gains per cap (Table I)
PID_HAND_GAINS = CONFIGS_DIR / "pid_hand_gains.json"  # the hand-tuned grid's winners (H1)
PID_FILTERED_GAINS = CONFIGS_DIR / "pid_filtered_gains.json"  # filtered PID (Table V)
LQR_GAINS = CONFIGS_DIR / "lqr_gains.json"  # LQR gains and the identified model (Table III)
RUNS_DIR = REPO_ROOT / "runs"  # checkpoints and results of uncommitted runs
