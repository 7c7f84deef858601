"""``python -m ballbeam_mjx <command>``: argument parsing and errors, nothing else: the
settings come from the arguments (which stay as parsed), the jobs' configs from
experiments/presets.py.

Every bad input (unknown option value, out-of-range physics, missing file, corrupt
checkpoint) ends as one line on stderr and exit status 2.

The command line is the entry point that composes the jobs (ballbeam_mjx/experiments/):
it picks a preset (experiments/presets.py) and hands the job its config. A job's module
loads only when its command runs, so ``--help`` and a bad option do not wait for every
job's imports (training, orbax, matplotlib: a second or two on 2 cores); the import in
each ``cmd_*`` says so.
"""

from __future__ import annotations

import argparse
import dataclasses
import importlib
import os
import sys
import time
from pathlib import Path
from typing import Optional

from . import observation, results
from .cap import CapError, VelocityCap
from .config import (REPO_ROOT, ConfigError, EnvConfig, EvalConfig, GeometricConfig,
                     PhysicsConfig, RewardConfig, TaskConfig, apply_overrides, describe,
                     parse_overrides, shown)
from .constants import RL_V_MAX


@dataclasses.dataclass(frozen=True)
class Settings:
    """All config sections, so ``--set section.field=value`` reaches any of them."""

    physics: PhysicsConfig = PhysicsConfig()
    geometric: GeometricConfig = GeometricConfig()
    task: TaskConfig = TaskConfig()
    reward: RewardConfig = RewardConfig()
    eval: EvalConfig = EvalConfig()

    @property
    def env(self) -> EnvConfig:
        return EnvConfig(physics=self.physics, geometric=self.geometric, task=self.task,
                         reward=self.reward)


class _Parser(argparse.ArgumentParser):
    def error(self, message):  # one line, exit 2
        self.exit(2, f"{self.prog}: error: {message}\n")


def _v_max(text: str) -> VelocityCap:
    try:
        return VelocityCap.parse(text)
    except CapError as err:
        raise argparse.ArgumentTypeError(str(err)) from None


def _stop_sr(text: str) -> Optional[float]:
    if text.lower() in ("none", "null", "off"):
        return None
    try:
        sr = float(text)
    except ValueError:
        sr = -1.0
    if not 0 < sr <= 100:
        raise argparse.ArgumentTypeError(f"invalid SR {text!r}: a percentage in (0, 100] or 'none'")
    return sr


def _common(p: argparse.ArgumentParser) -> None:
    p.add_argument("--set", dest="overrides", action="append", default=[],
                   metavar="SECTION.FIELD=VALUE",
                   help="override any config value, e.g. --set physics.ball_mass=0.06 "
                        "(sections: physics, geometric, task, reward, eval, train; "
                        "--set help lists every field, its default and its doc)")
    p.add_argument("--mjcf", help="path of the MJCF model (default: assets/mjcf/drone_ballbeam.xml)")
    p.add_argument("--goal", type=float, help="goal position p_g on the beam, m")
    p.add_argument("--episodes", type=int, help="evaluation episodes (default 1000)")
    p.add_argument("--deterministic", action="store_true",
                   help="bit-reproducible GPU runs for a seed on the same device (XLA's "
                        "deterministic ops; slower, PERF.md); the default stays fast")


def _parse_train(sub, common) -> None:
    p = sub.add_parser("train", help="train RPO (seeds vmapped), evaluate, print the Table I line")
    common(p)
    p.add_argument("--preset", default="auto", help="cpu, gpu, smoke or auto (gpu if one is present)")
    p.add_argument("--obs", choices=sorted(observation.SUBSETS), help="actor observation (default full)")
    p.add_argument("--v-max", type=_v_max, default=None,
                   help=f"velocity cap in m/s, or 'none' (default: --set task.v_max, else "
                        f"the RL row's, {RL_V_MAX})")
    p.add_argument("--steps", type=int, help="env steps per seed")
    p.add_argument("--seeds", type=int, help="number of seeds (vmapped)")
    p.add_argument("--run-dir", help="checkpoints, TensorBoard events and (without "
                                     "--write-results) results (default runs/train_<preset>_rl_<obs>)")
    p.add_argument("--logdir", help="TensorBoard event files (default <run-dir>/tensorboard)")
    p.add_argument("--resume", action="store_true", help="continue from the newest checkpoint")
    p.add_argument("--fresh", action="store_true",
                   help="start over: remove the run directory's checkpoints and results")
    p.add_argument("--write-results", action="store_true",
                   help="write the RL row into experiments/results/table1.json, the policy "
                        "file and the figures (the committed results)")
    p.add_argument("--stop-sr", type=_stop_sr, default=None,
                   help="end training once every seed's monitoring SR (%%) reaches this "
                        "(default 'none': the preset's whole budget)")
    p.add_argument("--stop-after-calls", type=int, help=argparse.SUPPRESS)
    p.set_defaults(func=cmd_train)


def _parse_eval(sub, common) -> None:
    p = sub.add_parser("eval", help="evaluate the committed PID gains, and re-evaluate every "
                                    "committed RL row from its policy file against the JSON")
    common(p)
    p.add_argument("--pid-gains", help="PID gains file (default experiments/configs/pid_gains.json)")
    p.add_argument("--results-dir", help="tables whose RL rows are re-evaluated from their "
                                         "policy files (default experiments/results)")
    p.add_argument("--no-policy", action="store_true", help="PID rows only")
    p.set_defaults(func=cmd_eval)


def _parse_design(sub, common) -> None:
    p = sub.add_parser("tune-pid", help="search PID gains per velocity cap, write gains, Table I PID rows, figure")
    common(p)
    p.add_argument("--preset", default="auto", help="cpu, gpu, smoke or auto; hand: the 27-point "
                   "hand-tuning grid, its winners to experiments/configs/pid_hand_gains.json "
                   "(RL-PID's hand-tuned start), its rows under runs/pid_hand")
    p.add_argument("--out-dir", help="write gains/table/figure here instead of the committed places")
    p.add_argument("--tuner", choices=("search", "cmaes"), default="search",
                   help="search: the gain search (Table I's PID rows); cmaes: CMA-ES over the "
                   "log gains from 3 starts, to experiments/configs/pid_cmaes_gains.json")
    p.set_defaults(func=cmd_tune)
    p = sub.add_parser("lqr", help="identify a linear model, design LQR per cap, write table3.json rows")
    common(p)
    p.add_argument("--preset", default="auto", help="cpu, gpu, smoke or auto")
    p.add_argument("--out-dir", help="write gains/table/figure here instead of the committed places")
    p.set_defaults(func=cmd_lqr)


def _parse_ablation(sub, common) -> None:
    p = sub.add_parser("ablation", help="train the Table II conditions (RL on PID inputs), write table2.json")
    common(p)
    p.add_argument("--hypothesis", default="all",
                   help="H1, H2, H3 or all (Table II), or obs: the observation-subset "
                        "ablation (table3.json, beyond the paper); see experiments/ablation.py")
    p.add_argument("--preset", default="auto", help="cpu, gpu, smoke or auto")
    p.add_argument("--steps", type=int, help="env steps per seed")
    p.add_argument("--seeds", type=int, help="seeds per condition (vmapped)")
    p.add_argument("--out-dir", help="write table2.json and the figure here (default: experiments/results "
                                      "for the gpu preset, runs/ablation_<preset> otherwise)")
    p.add_argument("--no-reuse", action="store_true",
                   help="obs: train the full-obs subset even when table1.json holds the identical run")
    p.set_defaults(func=cmd_ablation)


def _parse_robustness(sub, common) -> None:
    p = sub.add_parser("robustness", help="RL, PID and LQR under goal changes, impulses, plant "
                                          "changes, noise and latency -> table4.json + heat map")
    common(p)
    p.add_argument("--preset", default="auto", help="full or gpu (1000 episodes x 10 s), cpu (50), smoke (2 x 0.5 s) or auto")
    p.add_argument("--conditions", help="comma-separated subset of condition names (default all)")
    p.add_argument("--policy", help="RL policy file (default experiments/results/policies/rl_full.msgpack)")
    p.add_argument("--pid-gains", help="PID gains file (default experiments/configs/pid_gains.json)")
    p.add_argument("--lqr-gains", help="LQR gains file (default experiments/configs/lqr_gains.json)")
    p.add_argument("--out-dir", help="write table4.json and the heat map here (default: "
                                      "experiments/results for full and gpu, runs/robustness_<preset> otherwise)")
    p.set_defaults(func=cmd_robustness)


def _parse_sensing(sub, common) -> None:
    p = sub.add_parser("sensing", help="Table V: PID, filtered PID, LQR, LQG and RL under sensor "
                                       "noise and latency -> table5.json + noise_sr.png")
    common(p)
    p.add_argument("--preset", default="cpu",
                   help="full (1000 episodes x 10 s; gpu: the same), cpu (default) or smoke")
    p.add_argument("--policy", help="RL policy file (default experiments/results/policies/rl_full.msgpack)")
    p.add_argument("--pid-gains", help="PID gains file (default experiments/configs/pid_gains.json)")
    p.add_argument("--lqr-gains", help="LQR gains and model (default experiments/configs/lqr_gains.json)")
    p.add_argument("--reuse-gains", action="store_true",
                   help="skip the filtered PID search: evaluate the gains file already there")
    p.add_argument("--out-dir", help="write table5.json, noise_sr.png and pid_filtered_gains.json "
                                     "here (default: experiments/results and experiments/configs "
                                     "for full and gpu, runs/sensing_<preset> otherwise)")
    p.set_defaults(func=cmd_sensing)


# An auto|on|off switch as the library takes it (None: decided by the backend).
AUTO_ON_OFF = {"auto": None, "on": True, "off": False}


def _parse_brax_ppo(sub, common) -> None:
    p = sub.add_parser("brax-ppo", help="train stock Brax PPO on the Brax adapter, evaluate, "
                                        "write the 'Brax PPO (stock)' row of table1.json")
    common(p)
    p.add_argument("--preset", default="cpu",
                   help="gpu: Table I's budget (20M env steps x 5 seeds); cpu: ~10 min on 2 "
                        "cores, 1 seed; smoke: seconds of training, to check the command")
    p.add_argument("--out-dir", help="folder of table1.json and brax_ppo_history.json "
                                     "(default runs/brax_ppo_<preset>)")
    p.add_argument("--concurrent-seeds", choices=tuple(AUTO_ON_OFF), default="auto",
                   help="each seed's ppo.train call in a thread of its own, side by side "
                        "(auto: on an accelerator; the same results either way)")
    p.set_defaults(func=cmd_brax_ppo)


def _parse_report_bench(sub, common) -> None:
    p = sub.add_parser("report", help="regenerate experiments/results/REPORT.md from the result files")
    common(p)
    p.add_argument("--results-dir", help="folder with table1.json/table2.json (default experiments/results)")
    p.set_defaults(func=cmd_report)
    p = sub.add_parser("bench", help="throughput, compile time, time to solve, eval time, memory -> JSON")
    common(p)
    p.add_argument("--preset", default="auto", help="cpu, gpu or auto")
    p.add_argument("--no-solve", action="store_true", help="skip the time-to-solve runs")
    p.add_argument("--eval-only", action="store_true",
                   help="only the evaluation timing (phase 'eval' unless --tag)")
    p.add_argument("--solve-only", action="store_true",
                   help="only the time-to-solve runs (phase 'solve' unless --tag); on the "
                        "cpu preset: make train's job (1 seed, its monitor and stop, then the "
                        "final evaluation)")
    p.add_argument("--overlap-compile", choices=tuple(AUTO_ON_OFF), default="auto",
                   help="time to solve: compile the evaluator beside the first training call "
                        "(auto: on for an accelerator)")
    p.add_argument("--profile", action="store_true",
                   help="only the per-solver-limit profile: kernels and device time per step, "
                        "evaluation, training with and without SGD (phase 'profile' unless --tag)")
    p.add_argument("--solver-limits", default="",
                   help="--profile: the constraint solver's iteration limits to compare, e.g. "
                        "4/4,1/1u,1/1us (iterations/line search; u: the low-level loop "
                        "unrolled; s: the straight-line Cholesky, physics.small_linalg; "
                        "default: experiments/profile.py's SOLVER_LIMITS)")
    p.add_argument("--gym", action="store_true",
                   help="only the Gymnasium vector env's throughput at N = 1, 64, 1024 beside "
                        "the JAX env's (phase 'gym' unless --tag)")
    p.add_argument("--tag", default="", help="the phase's name in the device's bench file "
                                             "(default 'default')")
    p.add_argument("--solve-seeds", default=None,
                   help="time to solve on the gpu preset: the seed counts to run, e.g. 1 "
                        "(default 1,5)")
    p.set_defaults(func=cmd_bench)


def _beside(module: str):
    """The ``add_parser(sub, common)`` of a command defined beside what it runs."""
    return lambda sub, common: importlib.import_module(module, __package__).add_parser(sub, common)


# Every command, in --help's order, registered one way: an ``add_parser(sub, common)`` that
# adds its subparser (``common``: the options every command takes) and sets its ``func``,
# ``cmd(args, settings)``. The ones above are the paper's jobs; the rest live beside their code.
COMMANDS = (_parse_train, _parse_eval, _parse_design, _parse_ablation, _parse_robustness,
            _parse_sensing, _parse_brax_ppo, _parse_report_bench,
            *map(_beside, (".export", ".experiments.web", ".experiments.video",
                           ".experiments.sim2sim", ".experiments.fidelity", ".experiments.sweep",
                           ".experiments.noise_diagnosis", ".experiments.paper")))


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="python -m ballbeam_mjx",
                     description="Drone ball-balancing in MuJoCo-MJX: PID, SE(3) control, RPO.")
    sub = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)
    for add in COMMANDS:
        add(sub, _common)
    return parser


def _set(args) -> Settings:
    """The settings with the command line's --set overrides (but train.*) applied."""
    return apply_overrides(Settings(), [o for o in parse_overrides(args.overrides)
                                        if o.keys[0] != "train"])


def cap_of(args) -> Optional[VelocityCap]:
    """The cap the command line names, parsed (--v-max, else --set task.v_max); None: the
    command's default (an RL job's is the RL row's, the others' the task's)."""
    named = any(o.keys == ("task", "v_max") for o in parse_overrides(args.overrides))
    return getattr(args, "v_max", None) or (VelocityCap.parse(_set(args).task.v_max)
                                            if named else None)


def train_overrides(args) -> list:
    """The --set train.FIELD=VALUE overrides, within the train config."""
    return [o.within("train") for o in parse_overrides(args.overrides) if o.keys[0] == "train"]


def _settings(args) -> Settings:
    """Every config section from the command line (--set, --obs, --v-max, --goal, --mjcf,
    --episodes), validated; ``args`` is only read."""
    s, cap = _set(args), cap_of(args)
    task = s.task
    if getattr(args, "obs", None):
        task = dataclasses.replace(task, obs=args.obs)
    if cap is not None:
        task = dataclasses.replace(task, v_max=cap.value)
    if args.goal is not None:
        task = dataclasses.replace(task, p_g=args.goal)
    physics = s.physics
    if args.mjcf:
        physics = dataclasses.replace(physics, mjcf_path=str(Path(args.mjcf)))
    ev = s.eval if args.episodes is None else dataclasses.replace(s.eval, episodes=args.episodes)
    s = dataclasses.replace(s, task=task, physics=physics, eval=ev)
    s.env.validate()
    s.eval.validate()
    return s


def set_help(command: str) -> list[str]:
    """``--set help``: every section.field ``--set`` reaches for ``command``, its default
    and its doc (config.describe); ``train`` is brax-ppo's BraxPPOConfig, else TrainConfig."""
    from .experiments import brax_ppo  # lazy: loads only when asked
    from .rpo import TrainConfig
    sections = {f.name: type(f.default) for f in dataclasses.fields(Settings)}
    sections["train"] = brax_ppo.BraxPPOConfig if command == "brax-ppo" else TrainConfig
    return describe(sections)


def _rl_cap(args) -> Optional[float]:
    """An RL job's cap: the command line's (:func:`cap_of`), else the RL row's."""
    cap = cap_of(args)
    return RL_V_MAX if cap is None else cap.value


def _train_cfg(args, preset: str, base: Optional[dict] = None):
    """The preset's TrainConfig (of ``base``, default presets.TRAIN) with --steps, --seeds
    and --set train.* applied."""
    from .experiments import presets  # lazy: loads only when this command runs
    cfg = (base or presets.TRAIN)[preset]
    if args.steps is not None:
        cfg = dataclasses.replace(cfg, total_env_steps=args.steps)
    if args.seeds is not None:
        cfg = dataclasses.replace(cfg, num_seeds=args.seeds)
    return apply_overrides(cfg, train_overrides(args)).validate()


def cmd_train(args, s: Settings) -> None:
    from . import training  # lazy: loads only when this command runs
    from .experiments import presets, train  # lazy: loads only when this command runs
    if args.resume and args.fresh:
        raise ConfigError("--resume and --fresh exclude each other: continue a run or start over")
    preset = presets.pick(args.preset, presets.TRAIN)
    variant = training.Variant(obs=args.obs or s.task.obs, v_max=_rl_cap(args))
    training.env_config(s.env, [variant])  # a bad cap or observation fails here, at once
    name = f"rl_{variant.obs}"
    run_dir = Path(args.run_dir) if args.run_dir else results.RUNS_DIR / f"train_{preset}_{name}"
    home = results.RESULTS_DIR if args.write_results else run_dir
    where = train.Outputs(table=home / "table1.json",
                          policy=(results.POLICY_DIR if args.write_results else run_dir) / f"{name}.msgpack",
                          curve=home / f"{name}_learning_curve.png", timeseries=home / "rl_timeseries.png")
    out = train.run(s.env, _train_cfg(args, preset), variant, s.eval, run_dir, where,
                    resume=args.resume, fresh=args.fresh, stop_after_calls=args.stop_after_calls,
                    stop_when_sr=args.stop_sr,
                    logdir=Path(args.logdir) if args.logdir else None)
    if out.stopped:
        return
    prov = out.provenance
    first = ("no call left to train" if prov["compile_s"] is None  # resumed at the end
             else f"first call with compile {prov['compile_s']:.0f} s")
    print(f"done: {prov['wall_s']:.0f} s in all (training {prov['train_wall_s']:.0f} s, {first}, "
          f"evaluation {prov['eval_wall_s']:.0f} s); results in {shown(home)}")


def cmd_eval(args, s: Settings) -> None:
    """The PID gains (committed, or --pid-gains) on the evaluation set, then every committed
    row of Tables I-III rebuilt (RL from its policy, PID from its gains, LQR from its K)
    and compared with the committed JSON, copies with their source rows."""
    from .design import pid_search  # lazy: loads only when this command runs
    from .experiments import recheck, tune_pid  # lazy: loads only when this command runs
    gains = pid_search.load_gains(Path(args.pid_gains) if args.pid_gains else pid_search.GAINS_PATH)
    rows, _ = tune_pid.pid_rows(s.env, gains, s.eval, spread_seeds=())
    print(f"evaluation set: {s.eval.episodes} episodes x {s.eval.duration_s:g} s, seed {s.eval.seed}, "
          f"p_g = {s.task.p_g} m")
    print(results.format_table(rows))
    if args.no_policy:
        return
    t0, where = time.time(), Path(args.results_dir) if args.results_dir else results.RESULTS_DIR
    found = recheck.recheck(where, recheck.protocol_of(s.eval))
    if found and recheck.protocol_of(s.eval) is None:  # each table's own protocol: the records
        print(f"wrote {recheck.write_records(found, where, time.time() - t0)}")
    from .experiments import drift  # lazy: loads only when this command runs
    old = drift.stale(Path(args.results_dir) if args.results_dir else results.RESULTS_DIR)
    print(f"{len(old)} committed row(s) made with a config today's presets no longer give"
          + (" (regenerate them: make paper-gpu):" if old else "."))
    for s in old:
        print(f"  STALE {drift.describe(s)}")
    if not found:
        print("no committed row to re-evaluate yet: run `make paper-gpu` (or `make train`)")
    chaotic = [f"{r['table']} {r['name']}" for r in found if r.get("chaotic")]
    if chaotic:
        print(f"{len(chaotic)} row(s) uncheckable by re-evaluation (rounding alone moves them "
              f"further than the bound; each committed value inside its span): "
              + "; ".join(chaotic))
    if any(r["ok"] is False for r in found):
        raise ConfigError("some re-evaluated rows differ from the committed JSON (DIFFERS or "
                          "STALE above)")


def _out_paths(args, names: dict) -> dict:
    """{keyword: --out-dir/file} for the names, or {} without --out-dir."""
    return {k: Path(args.out_dir) / f for k, f in names.items()} if args.out_dir else {}


def cmd_tune(args, s: Settings) -> None:
    from .experiments import tune_pid, presets  # lazy: loads only when this command runs
    if args.tuner == "cmaes":
        preset = presets.pick(args.preset, presets.PID_CMAES)
        kw = tune_pid.cmaes_paths(Path(args.out_dir) if args.out_dir else None)
        tune_pid.run_cmaes(presets.PID_CMAES[preset], preset, s.env, s.eval, **kw)
        return
    preset = presets.pick(args.preset, presets.PID_SEARCH)
    kw = _out_paths(args, {"gains_path": "pid_gains.json", "table_path": "table1.json",
                           "fig_path": "pid_timeseries.png"})
    if preset == "hand" and not args.out_dir:  # RL-PID's hand-tuned start, not Table I's rows
        from .design.pid_search import HAND_GAINS_PATH  # lazy: as the command's other imports
        kw = {"gains_path": HAND_GAINS_PATH,
              "table_path": results.RUNS_DIR / "pid_hand" / "table1.json",
              "fig_path": results.RUNS_DIR / "pid_hand" / "pid_timeseries.png"}
    tune_pid.run(presets.PID_SEARCH[preset], preset, s.env, s.eval, **kw)


def cmd_lqr(args, s: Settings) -> None:
    from .experiments import tune_lqr, presets  # lazy: loads only when this command runs
    preset = presets.pick(args.preset, presets.LQR)
    kw = _out_paths(args, {"gains_path": "lqr_gains.json", "table_path": "table3.json",
                           "fig_path": "lqr_timeseries.png"})
    kw.setdefault("fig_path", results.RESULTS_DIR / "lqr_timeseries.png")
    tune_lqr.run(presets.LQR[preset], preset, s.env, s.eval, **kw)


def cmd_ablation(args, s: Settings) -> None:
    from .experiments import ablation, presets  # lazy: loads only when this command runs
    preset = presets.pick(args.preset, presets.TRAIN)
    plan = presets.ablation_plan(preset, args.hypothesis)
    conditions = ablation.conditions_for(args.hypothesis, caps=plan.caps)
    cfg, stop = _train_cfg(args, preset, {preset: plan.train}), plan.stop
    out = Path(args.out_dir) if args.out_dir else (
        results.RESULTS_DIR if preset == "gpu" else results.RUNS_DIR / f"ablation_{preset}")
    if args.hypothesis in ("obs", "H3"):  # identically trained subsets: Table III
        table = out / "table3.json"
        doc = ablation.run(conditions, s.env, cfg, s.eval, table, None,
                           results.RUNS_DIR / f"obs_ablation_{preset}", table_name="table3",
                           bar_path=out / "obs_ablation.png", policy_dir=out / "policies",
                           reuse_from=None if args.no_reuse else results.RESULTS_DIR / "table1.json",
                           stop=stop)
    else:
        table = out / "table2.json"
        doc = ablation.run(conditions, s.env, cfg, s.eval, table, out / "ablation_timeseries.png",
                           results.RUNS_DIR / f"ablation_{preset}", policy_dir=out / "policies",
                           stop=stop)
    print("\n".join(ablation.verdict_lines(args.hypothesis, doc, cfg, preset, table,
                                            keys=[c.key for c in conditions])))


def _conditions(text: Optional[str]):
    from .experiments import robustness  # lazy: loads only when this command runs
    if not text:
        return robustness.CONDITIONS
    known = {c.name: c for c in robustness.CONDITIONS}
    names = [n.strip() for n in text.split(",")]
    bad = [n for n in names if n not in known]
    if bad:
        raise ConfigError(f"unknown robustness condition(s) {bad}: choose from {list(known)}")
    return tuple(known[n] for n in names)


def cmd_robustness(args, s: Settings) -> None:
    from .design import controllers, lqr_design, pid_search  # lazy: loads only when this command runs
    from .experiments import presets, robustness  # lazy: loads only when this command runs
    preset = presets.pick(args.preset, presets.ROBUSTNESS)
    episodes, duration = presets.ROBUSTNESS[preset]
    ev = dataclasses.replace(s.eval, duration_s=duration,
                             episodes=episodes if args.episodes is None else args.episodes)
    out = Path(args.out_dir) if args.out_dir else (
        results.RESULTS_DIR if preset in ("gpu", "full") else results.RUNS_DIR / f"robustness_{preset}")
    robustness.run(s.env, ev, out / "table4.json", out / "robustness_sr.png",
                   Path(args.policy) if args.policy else controllers.POLICY_PATH,
                   Path(args.pid_gains) if args.pid_gains else pid_search.GAINS_PATH,
                   Path(args.lqr_gains) if args.lqr_gains else lqr_design.GAINS_PATH,
                   _conditions(args.conditions))


def _sensing_outputs(args, name: str, trains: bool):
    """Where ``make sensing`` writes: --out-dir, the committed places (full, gpu), or
    runs/sensing_<preset>; the noise-trained policies beside the table when it trains them."""
    from .design.sensor_noise import FILTERED_GAINS_PATH  # lazy: loads only when this command runs
    from .experiments.sensing_table import Outputs  # lazy: loads only when this command runs
    if not args.out_dir and name in ("full", "gpu"):
        return Outputs(results.RESULTS_DIR / "table5.json", results.RESULTS_DIR / "noise_sr.png",
                       FILTERED_GAINS_PATH, results.POLICY_DIR)
    d = Path(args.out_dir) if args.out_dir else results.RUNS_DIR / f"sensing_{name}"
    return Outputs(d / "table5.json", d / "noise_sr.png", d / "pid_filtered_gains.json",
                   d / "policies" if trains else results.POLICY_DIR)


def cmd_sensing(args, s: Settings) -> None:
    from .design import controllers, lqr_design, pid_search  # lazy: loads only when this command runs
    from .experiments import presets, sensing_table  # lazy: loads only when this command runs
    name = presets.pick(args.preset, presets.SENSING)
    preset = presets.SENSING[name]
    ev = dataclasses.replace(s.eval, duration_s=preset.duration_s,
                             episodes=preset.episodes if args.episodes is None else args.episodes)
    sensing_table.run(s.env, ev, preset, name, _sensing_outputs(args, name, preset.train is not None),
                Path(args.policy) if args.policy else controllers.POLICY_PATH,
                Path(args.pid_gains) if args.pid_gains else pid_search.GAINS_PATH,
                Path(args.lqr_gains) if args.lqr_gains else lqr_design.GAINS_PATH,
                reuse_gains=args.reuse_gains)


def cmd_brax_ppo(args, s: Settings) -> None:
    """Full observation, v_max 0.5 (Table I's RL row) unless --set task.v_max/obs say
    otherwise; --set train.FIELD=VALUE edits the preset (BraxPPOConfig's fields)."""
    from .experiments import brax_ppo, presets  # lazy: loads only when this command runs
    if args.preset not in presets.BRAX_PPO:
        raise ConfigError(f"unknown preset {args.preset!r}: choose one of {sorted(presets.BRAX_PPO)}")
    cfg = presets.BRAX_PPO[args.preset]
    edits = train_overrides(args)
    cfg = apply_overrides(cfg, edits).validate()
    task = dataclasses.replace(s.task, v_max=_rl_cap(args))
    env_cfg = dataclasses.replace(s.env, task=task).validate()
    out_dir = Path(args.out_dir) if args.out_dir else results.RUNS_DIR / f"brax_ppo_{args.preset}"
    budget = presets.BRAX_PPO_BUDGETS[args.preset] if not edits else (
        f"{args.preset} preset with {', '.join(map(str, edits))}: {cfg.env_steps:,} env steps "
        f"per seed, {cfg.num_seeds} seed(s)")
    brax_ppo.run(env_cfg, cfg, s.eval, out_dir, budget,
                 concurrent=AUTO_ON_OFF[args.concurrent_seeds])


def cmd_report(args, s: Settings) -> None:
    from .experiments import report  # lazy: loads only when this command runs
    if args.results_dir:
        folder = Path(args.results_dir)
        if not folder.is_dir() or not any(folder.glob("table*.json")):
            raise ConfigError(f"--results-dir {shown(folder)} holds no result table (table*.json)")
        path = report.write(folder)
    else:  # the committed results also refresh the README's tables
        path = report.write(results.RESULTS_DIR, readme=REPO_ROOT / "README.md")
    print(path.read_text())


def _solve_seeds(text: str) -> tuple[int, ...]:
    try:
        seeds = tuple(int(n) for n in text.split(","))
    except ValueError:
        seeds = ()
    if not seeds or min(seeds) < 1:
        raise ConfigError(f"--solve-seeds must be positive seed counts like 1,5; got {text!r}")
    return seeds


def cmd_bench(args, s: Settings) -> None:
    from .experiments import bench, physics_setting, presets, profile  # lazy: loads only when run
    preset = presets.pick(args.preset, presets.BENCH_SIZES)
    train_cfg = presets.TRAIN[preset]
    solve = presets.bench_solve(preset, s.eval.episodes, args.no_solve, args.solve_only)
    if args.solve_seeds and solve.train is not None and preset == "gpu":
        solve = dataclasses.replace(solve, seeds=_solve_seeds(args.solve_seeds))
    if args.tag and not args.tag.replace("_", "").replace("-", "").isalnum():
        raise ConfigError(f"--tag must be letters, digits, '-' or '_', got {args.tag!r}")
    if args.solve_only and solve.train is None:
        raise ConfigError("--solve-only and --no-solve exclude each other")
    tag = args.tag or ("solve" if args.solve_only else "eval" if args.eval_only
                       else "profile" if args.profile else "")
    if args.gym:
        bench.run_gym(s.env, tag=args.tag or "gym")
        return
    if args.profile:
        profile.run_profile(train_cfg, s.eval, s.env, tag=tag,
                            limits=physics_setting.parse(args.solver_limits)
                            if args.solver_limits else None)
        return
    bench.run(presets.BENCH_SIZES[preset], train_cfg, solve.train, s.eval, s.env, tag=tag,
              solve_only=args.solve_only, eval_only=args.eval_only,
              overlap_compile=AUTO_ON_OFF[args.overlap_compile],
              solve_seeds=solve.seeds, stop_sr=solve.stop_sr)


DETERMINISTIC_FLAG = "--xla_gpu_deterministic_ops=true"


def deterministic_mode() -> None:
    """XLA's deterministic GPU ops (no atomics in reductions and scatters): the same seed on
    the same device gives the same bits. Read when the backend starts, so set before any
    computation; provenance records it (XLA_FLAGS). The CPU backend is deterministic anyway."""
    flags = os.environ.get("XLA_FLAGS", "")
    if DETERMINISTIC_FLAG not in flags:
        os.environ["XLA_FLAGS"] = f"{flags} {DETERMINISTIC_FLAG}".strip()


def main(argv=None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if "help" in args.overrides:
        print("\n".join(set_help(args.command)))
        return 0
    if args.deterministic:
        deterministic_mode()
    results.git_commit()  # the commit of the code that runs, read before the work starts
    try:
        settings = _settings(args)
        args.func(args, settings)
    except ConfigError as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("interrupted: checkpoints written so far are kept; continue with --resume",
              file=sys.stderr)
        return 130
    return 0
