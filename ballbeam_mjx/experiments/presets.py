"""Every pipeline's presets in one place: how big each run is on a GPU, on 2 CPU cores,
and in the tests (smoke). The paper's own constants (caps, the RL cap, the curriculum,
seeds) are in ballbeam_mjx/constants.py. The config classes are the library's; the
command line (cli.py) picks a preset and hands the job its config, so no job imports this.

``auto`` picks "gpu" when an accelerator is present and "cpu" otherwise.
"""

from __future__ import annotations

import dataclasses
from typing import Optional

import jax

from .. import training
from .brax_ppo import BraxPPOConfig
from ..config import ConfigError
from ..design.cmaes_tune import CMAConfig
from ..design.lqr_design import LQRPreset
from ..design.pid_search import SearchConfig, hand_grid
from ..design.sensor_noise import FilteredSearchConfig, SensingPreset
from ..randomize import DEFAULT_RANGES
from ..rpo import TrainConfig
from ..sensing import FILTER
from .bench import SOLVE_SEEDS, SOLVED_SR

# The CPU preset before the sweep: 16 epochs x 4 minibatches on a 64 x 64 network, the
# learning rate decaying 3e-4 -> 3e-5 over 3.6M env steps. The sweep's reference, and still
# the training of the ablation's CPU plans (their times and verdicts in docs/training.md).
CPU_16_EPOCHS = TrainConfig(num_envs=256, unroll_length=32, num_minibatches=4, num_epochs=16,
                            hidden=(64, 64), total_env_steps=3_600_000, learning_rate_end=3e-5,
                            num_seeds=1, iterations_per_call=20, eval_episodes=64,
                            checkpoint_every=2)
TRAIN = {
    # 2 CPU cores (`make train`), chosen by the sweep (PERF.md, "Training presets by
    # measurement"): 4 epochs x 8 minibatches and the learning rate decaying 1e-3 -> 1e-4
    # over 2.4M env steps. Of the candidates it alone had every seed (0-2) at SR 100% below
    # 3.6M env steps (its monitor: 1.3M), with a quarter of the 16 epochs' SGD per env step.
    # It trains its whole budget: the small rate at the end is where the steady-state
    # error falls.
    "cpu": dataclasses.replace(CPU_16_EPOCHS, num_epochs=4, num_minibatches=8,
                               learning_rate=1e-3, learning_rate_end=1e-4,
                               total_env_steps=2_400_000),
    # One H100/H200: the paper's 5 seeds in one program. 20 iterations (2.6M env steps per
    # run) between monitoring evaluations, 8 over the budget: the evaluation is latency-bound
    # (at 10 iterations, 2.1 of the 4.1 s of each of Table I's calls 2-16 went to other
    # than training: experiments/logs/paper-gpu.log, PERF.md's paper-gpu section).
    "gpu": TrainConfig(iterations_per_call=20),
    # Tests.
    "smoke": TrainConfig(num_envs=16, unroll_length=8, num_minibatches=2, num_epochs=1,
                         total_env_steps=256, num_seeds=1, iterations_per_call=1,
                         eval_episodes=4, checkpoint_every=1),
}

# `make sweep` / `make sweep-gpu` (experiments/sweep.py): each training preset's candidate
# knobs, measured for the env steps a run needs (quality, seeds as the preset runs them:
# the CPU preset's 3, the GPU's 5) and for what a call costs (speed: the update's share).
# Each preset is one of its candidates (seeds aside). What was chosen and why: PERF.md.
def _cpu(**changes) -> TrainConfig:
    """A CPU candidate: the preset before the sweep with ``changes``, at the sweep's 3 seeds."""
    return dataclasses.replace(CPU_16_EPOCHS, num_seeds=3, **changes)


SWEEP = {
    "cpu": {
        "e16_3.6M": _cpu(),
        "e8_2.4M": _cpu(num_epochs=8, total_env_steps=2_400_000),
        "e4_2.4M": _cpu(num_epochs=4, total_env_steps=2_400_000),
        "e16_2.4M": _cpu(total_env_steps=2_400_000),
        "e8_lr6e-4_2.4M": _cpu(num_epochs=8, total_env_steps=2_400_000, learning_rate=6e-4,
                               learning_rate_end=6e-5),
        "e4_lr1e-3_2.4M": _cpu(num_epochs=4, total_env_steps=2_400_000, learning_rate=1e-3,
                               learning_rate_end=1e-4),
        "e4_mb8_lr1e-3_2.4M": _cpu(num_epochs=4, num_minibatches=8, total_env_steps=2_400_000,
                                   learning_rate=1e-3, learning_rate_end=1e-4),
        "e8_mb8_2.4M": _cpu(num_epochs=8, num_minibatches=8, total_env_steps=2_400_000),
    },
    "gpu": {
        "e4_mb16_4096": TRAIN["gpu"],
        "e4_mb8_4096": dataclasses.replace(TRAIN["gpu"], num_minibatches=8),
        "e2_mb16_4096": dataclasses.replace(TRAIN["gpu"], num_epochs=2),
        "e4_mb16_8192": dataclasses.replace(TRAIN["gpu"], num_envs=8192, iterations_per_call=10),
        "e2_mb8_8192": dataclasses.replace(TRAIN["gpu"], num_envs=8192, num_epochs=2,
                                           num_minibatches=8, iterations_per_call=10),
    },
    "smoke": {"smoke": TRAIN["smoke"],
              "smoke_e2": dataclasses.replace(TRAIN["smoke"], num_epochs=2)},
}

# `make ablation H=...`: what each preset trains, how long, and when it stops. On a GPU
# every condition at the paper's budget (Table I's TrainConfig, the whole budget). The cpu
# preset is sized for an indicative verdict within 10 minutes on 2 cores (1 seed): make
# train's networks and epochs, a monitoring evaluation every 10 iterations, and (H1, H2)
# every program ends once each run is solved or has gone 2 calls without gaining 2 SR
# points (training.finished); H1 and H2 train at 2 of the caps. Measured times: PERF.md.
@dataclasses.dataclass(frozen=True)
class AblationPlan:
    """The training of one `make ablation H=...` on one preset."""

    train: TrainConfig
    stop: training.Loop = training.Loop()
    caps: Optional[tuple] = None  # the velocity caps it trains at (None: every cap)


_ABLATION_CPU = AblationPlan(  # a constant learning rate: these runs stop when solved
    dataclasses.replace(CPU_16_EPOCHS, total_env_steps=1_200_000, iterations_per_call=10,
                        learning_rate_end=None),
    training.Loop(stop_when_sr=100.0, plateau_calls=2))
ABLATION = {
    "cpu": _ABLATION_CPU,
    # H1's and H2's programs hold 9 runs (with the hand-tuned start) at PID's 3 caps and 8
    # at the 4, too many for 10 minutes: at 0.1 and 0.5 (the caps where PID does best and
    # worst of those it is judged at; with no cap every controller fails, so no verdict is
    # drawn there) they hold 6 and 4.
    ("cpu", "H1"): dataclasses.replace(_ABLATION_CPU, caps=(0.1, 0.5)),
    ("cpu", "H2"): dataclasses.replace(_ABLATION_CPU, caps=(0.1, 0.5)),
    # H3's 2 runs: the full observation's budget on this preset (make train solves after
    # 1-1.6M env steps; at 1.2M this program's full-observation run had not), and no
    # plateau stop: the 64-episode monitor read its slow start (SR 0, 0, 6, 0, 0, 0 over
    # the first 490k env steps while its return rose from -155 to 8) as a plateau.
    ("cpu", "H3"): AblationPlan(dataclasses.replace(_ABLATION_CPU.train,
                                                    total_env_steps=2_000_000),
                                training.Loop(stop_when_sr=100.0)),
}


def ablation_plan(preset: str, hypothesis: Optional[str]) -> AblationPlan:
    """The plan of ``make ablation H=hypothesis`` on ``preset``: its own entry, else the
    preset's, else the preset's Table I training at its whole budget."""
    return ABLATION.get((preset, hypothesis)) or ABLATION.get(preset) or AblationPlan(TRAIN[preset])


# The GPU's search: the two-stage grid (2048 log-uniform draws x 256 training episodes per
# cap, the best 32 re-scored on 1000, 3 rounds of refinement: 700,288 candidate-episodes per
# cap), the search Table I's committed gains come from. "gpu-halving" draws the same 2048
# through rungs of 8 -> 32 -> 128 -> 1000 episodes keeping a quarter each time (21% of the
# grid's episodes), but on one H200 at 9d8b82a its winner at v_max 0.5 scored 39.6 on the
# training objective against the grid's 47.6 (36.8% SR on the evaluation set against 44.0%;
# experiments/logs/paper-gpu_h200_9d8b82a.log, PERF.md, PID search): it loses the best PID
# where the PID is hardest to tune, so it is not the default.
PID_SEARCH = {
    "gpu": SearchConfig(candidates=2048, episodes_stage1=256, finalists=32,
                        episodes_stage2=1000, refine_rounds=3, refine_candidates=48, chunk=1024),
    "gpu-halving": SearchConfig(candidates=2048, episodes_stage1=8, finalists=32,
                                episodes_stage2=1000, refine_rounds=2, refine_candidates=32,
                                chunk=1024, rungs=((2048, 8), (512, 32), (128, 128), (32, 1000))),
    "cpu": SearchConfig(candidates=48, episodes_stage1=16, finalists=4, episodes_stage2=64,
                        refine_rounds=1, refine_candidates=8, chunk=48),
    "smoke": SearchConfig(candidates=4, episodes_stage1=2, finalists=2, episodes_stage2=2,
                          refine_rounds=1, refine_candidates=2, chunk=4),
    # Hand tuning: the 27 points of the coarse grid (pid_search.HAND_GRID) and nothing drawn,
    # one rung on 1000 training episodes per cap, no refinement, no widening.
    "hand": SearchConfig(candidates=len(hand_grid()), include=hand_grid(), finalists=len(hand_grid()),
                         episodes_stage2=1000, rungs=((len(hand_grid()), 1000),),
                         refine_rounds=0, max_widen=0, chunk=3 * len(hand_grid())),
}

# CMA-ES over the log gains (make tune-pid-cmaes), each matched to the gain search of the
# same name: its training episodes and at least its candidate-episodes per cap, per start.
# Population 8 (CMA-ES's default for 3 parameters is 7): on the GPU 88 generations of 1000
# episodes (704,000 >= the search's 700,288; 315 s on one H100 for 3 starts x 3 caps, the
# rows included); on the CPU 3 of 64 (1,536 = the search's).
# Smoke: one cap, 2 generations of 4 candidates on 2 episodes (16 = the smoke search's).
PID_CMAES = {"gpu": CMAConfig(search=PID_SEARCH["gpu"], popsize=8),
             "cpu": CMAConfig(search=PID_SEARCH["cpu"], popsize=8),
             "smoke": CMAConfig(search=PID_SEARCH["smoke"], popsize=4, caps=(0.1,))}

LQR = {"gpu": LQRPreset(id_episodes=2048, tune_episodes=1000),
       "cpu": LQRPreset(),
       "smoke": LQRPreset(id_episodes=16, id_duration_s=1.0, tune_episodes=4)}

# Robustness: (episodes, seconds). "full" is the evaluation protocol on any device.
ROBUSTNESS = {"gpu": (1000, 10.0), "full": (1000, 10.0), "cpu": (50, 10.0), "smoke": (2, 0.5)}

# Sensing (Table V): the filtered PID's search (smaller than tune-pid's: every episode is
# noisy, 10 s, and the CPU runs it) and the evaluation. "full" is the evaluation protocol
# (and "gpu" the same on a GPU). The box does not widen: with |a| clipped at a_max a larger
# Kp soon changes little, and in a CPU trial (cpu preset) widening chased the winners' Kp
# from 1024 to 65536 while their scores fell (28.7 -> 24.0 at cap 0.1, noise in the
# scores); the gains file records each winner's distance to the bounds.
# Full: a search of about 43k noisy 10 s episodes (15 min on 2 cores), then 13 runs x 5
# conditions x 1000 episodes (about 22 min).
_SENSING_FULL = SensingPreset(search=FilteredSearchConfig(
    candidates=256, episodes_stage1=32, finalists=16, episodes_stage2=128, refine_rounds=2,
    refine_candidates=16, chunk=256, max_widen=0))
# The noise-trained RL (Table V): noise scale ~ U[0, 3] x NOISE_STD per episode, ball and
# beam mass +-30%, rope +-20% (a bank of 64 plants), at Table I's budget and seeds.
# The actor reads e, e', e'' through the filter of PID's information (sensing.FILTER), the
# one the filtered PID's law uses: both RL actors see the same filtered derivatives, so
# "full vs PID information under noise" differs in the information only.
NOISE_TRAINING = dict(obs_noise=(0.0, 3.0), randomize=DEFAULT_RANGES, plants=64,
                      obs_filter=FILTER)
SENSING = {
    "full": _SENSING_FULL,
    # One GPU: the filtered PID searched at the PID search's scale; the noise-trained RL.
    "gpu": SensingPreset(search=FilteredSearchConfig(
        candidates=1024, episodes_stage1=128, finalists=32, episodes_stage2=1000,
        refine_rounds=3, refine_candidates=48, chunk=1024, max_widen=0),
        train=dataclasses.replace(TRAIN["gpu"], **NOISE_TRAINING)),
    # 2 CPU cores: about 6 minutes.
    "cpu": SensingPreset(search=FilteredSearchConfig(
        candidates=64, episodes_stage1=16, finalists=8, episodes_stage2=64, refine_rounds=2,
        refine_candidates=16, chunk=64, max_widen=0), episodes=50),
    # Every search call of one shape (3 x 3 >= chunk, equal episodes): one compile.
    "smoke": SensingPreset(search=FilteredSearchConfig(
        candidates=8, episodes_stage1=2, finalists=3, episodes_stage2=2, refine_rounds=1,
        refine_candidates=3, chunk=8, max_widen=0), episodes=2, duration_s=0.5,
        train=dataclasses.replace(TRAIN["smoke"], **dict(NOISE_TRAINING, plants=2))),
}

# Bench: env batch sizes of the throughput rows.
BENCH_SIZES = {"cpu": (256, 1024, 4096),
               "gpu": (256, 1024, 4096, 16384, 65536, 262144, 524288)}


@dataclasses.dataclass(frozen=True)
class BenchSolve:
    """``make bench``'s time-to-solve job: the TrainConfig it trains (None: no such job),
    the seed counts it times and the monitoring SR it stops at (None: the whole budget)."""

    train: Optional[TrainConfig]
    seeds: tuple = SOLVE_SEEDS
    stop_sr: Optional[float] = SOLVED_SR


def bench_solve(preset: str, eval_episodes: int, no_solve: bool, solve_only: bool) -> BenchSolve:
    """The gpu preset: until SR 100% on ``eval_episodes`` (40M env steps at most); with
    --solve-only on the cpu preset, make train's own job (1 seed, its whole budget, its
    monitor and stop); else none (the cpu preset's bench, or --no-solve)."""
    train_cfg = TRAIN[preset]
    if no_solve:
        return BenchSolve(None)
    if preset == "gpu":
        return BenchSolve(dataclasses.replace(
            train_cfg, eval_episodes=eval_episodes, iterations_per_call=5,
            total_env_steps=40_000_000, checkpoint_every=1000))
    return BenchSolve(train_cfg, (1,), None) if solve_only else BenchSolve(None)


# Stock Brax PPO on the Brax adapter (brax_ppo.py), and what each budget is, for its row.
BRAX_PPO = {
    # Table I's budget: 20M env steps per seed, 5 seeds (one H100/H200).
    "gpu": BraxPPOConfig(),
    # 2 CPU cores, 1 seed: the batch and the env steps of the RL row's first CPU run (256
    # envs, 1.64M env steps, where its monitor first said SR 100%), so the two trainers
    # compare at about the same budget.
    "cpu": BraxPPOConfig(num_timesteps=1_638_400, num_envs=256, batch_size=64,
                         num_minibatches=4, num_seeds=1),
    # Tests and a check that the command runs end to end.
    "smoke": BraxPPOConfig(num_timesteps=160, num_envs=8, unroll_length=5, batch_size=8,
                           num_minibatches=2, num_updates_per_batch=1, episode_length=10,
                           hidden=(32, 32), num_seeds=1),
}
BRAX_PPO_BUDGETS = {
    "gpu": "Table I budget: 20M env steps per seed (20,971,520, as the RL row), 5 seeds",
    "cpu": "CPU budget (2 cores): 1.64M env steps, 1 seed (as RPO's CPU run); not Table I's budget",
    "smoke": "smoke: a few hundred env steps; not a result",
}


def pick(name: str, known: dict) -> str:
    """The preset name: ``auto`` resolved by the backend; an unknown name is an error."""
    if name == "auto":
        name = "gpu" if jax.default_backend() == "gpu" else "cpu"
    if name not in known:
        raise ConfigError(f"unknown preset {name!r}: choose one of {sorted(known)} or auto")
    return name
