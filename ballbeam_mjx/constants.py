"""The paper's constants in one place: velocity caps, the RL row's cap, the curriculum,
and the seeds that keep training, tuning and evaluation data apart.

Plain numbers only (no imports from the package), so configs, the library and the
experiments can all read them. Every pipeline's presets are in experiments/presets.py.
"""

# Velocity caps |v_rz| <= v_max (m/s) of the paper's PID rows (Table I) and of its
# ablation (Table II, which adds "no cap", written None).
PID_CAPS = (0.1, 0.3, 0.5)
ABLATION_CAPS = PID_CAPS + (None,)

# The cap of the full-observation RL row (Table I). The paper does not say whether its RL
# had one; PID fails at this cap, so beating PID here is not a cap effect.
RL_V_MAX = 0.5

# The paper's e_goal curriculum for the ablation: (training progress, e_goal in m).
PAPER_CURRICULUM = ((0.0, 0.3), (1.0 / 3.0, 0.15), (2.0 / 3.0, 0.05))

# Seeds. The evaluation set is drawn from EVAL_SEED and nothing else touches it; the PID
# search and the LQR design tune on initial states drawn from their own seeds.
EVAL_SEED = 12345
MONITOR_SEED = 24680  # the monitoring evaluation during training: never the evaluation set
# Three further evaluation sets a one-run row (PID, LQR) is also evaluated on: how much its
# numbers depend on the 1000 initial states drawn (a chaotic row moves by several points).
SPREAD_EVAL_SEEDS = (13345, 14345, 15345)
PID_SEARCH_SEEDS = (1001, 1002)  # stage 1, stage 2
LQR_ID_SEED, LQR_TUNE_SEED = 7, 54321  # identification rollouts, weight selection

# The engine cross-check (docs/tools.md): MJX and MuJoCo's C engine agree on a row when SR is
# within this many points and CONT within this many seconds.
SIM2SIM_SR_TOL_PTS = 2.0
SIM2SIM_CONT_TOL_S = 0.05
