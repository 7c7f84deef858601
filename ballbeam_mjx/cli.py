"""``python -m ballbeam_mjx <command>``: argument parsing and errors, nothing else.

Every bad input (unknown option value, out-of-range physics, missing file, corrupt
checkpoint) ends as one line on stderr and exit status 2.
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
from pathlib import Path
from typing import Optional

from .config import (OBS_MODES, ConfigError, EnvConfig, EvalConfig, GeometricConfig,
                     PhysicsConfig, RewardConfig, TaskConfig, apply_overrides)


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


_UNSET = object()  # --v-max not given (None means "no cap")


class _Parser(argparse.ArgumentParser):
    def error(self, message):  # one line, exit 2
        self.exit(2, f"{self.prog}: error: {message}\n")


def _v_max(text: str) -> Optional[float]:
    if text.lower() in ("none", "null", "inf"):
        return None
    try:
        return float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"invalid cap {text!r}: a number in m/s or 'none'")


def _common(p: argparse.ArgumentParser) -> None:
    p.add_argument("--set", dest="overrides", action="append", default=[],
                   metavar="SECTION.FIELD=VALUE",
                   help="override any config value, e.g. --set physics.ball_mass=0.06 "
                        "(sections: physics, geometric, task, reward, eval, train)")
    p.add_argument("--mjcf", help="path of the MJCF model (default: assets/mjcf/drone_ballbeam.xml)")
    p.add_argument("--goal", type=float, help="goal position p_g on the beam, m")
    p.add_argument("--episodes", type=int, help="evaluation episodes (default 1000)")


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="python -m ballbeam_mjx",
                     description="Drone ball-balancing in MuJoCo-MJX: PID, SE(3) control, RPO.")
    sub = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)

    p = sub.add_parser("train", help="train RPO (seeds vmapped), evaluate, print the Table I line")
    _common(p)
    p.add_argument("--preset", default="auto", help="cpu, gpu, smoke or auto (gpu if one is present)")
    p.add_argument("--obs", choices=sorted(OBS_MODES), help="actor observation (default full)")
    p.add_argument("--v-max", type=_v_max, default=_UNSET, help="velocity cap in m/s, or 'none'")
    p.add_argument("--steps", type=int, help="env steps per seed")
    p.add_argument("--seeds", type=int, help="number of seeds (vmapped)")
    p.add_argument("--run-dir", help="checkpoint folder (default runs/train_<preset>)")
    p.add_argument("--resume", action="store_true", help="continue from the newest checkpoint")
    p.add_argument("--fresh", action="store_true", help="discard old checkpoints in --run-dir")
    p.add_argument("--write-results", action="store_true",
                   help="write the RL row into experiments/results/table1.json, the policy "
                        "file and the figures (the committed results)")
    p.add_argument("--stop-after-calls", type=int, help=argparse.SUPPRESS)

    p = sub.add_parser("eval", help="evaluate the committed PID gains (and RL policy) on the evaluation set")
    _common(p)
    p.add_argument("--pid-gains", help="PID gains file (default experiments/configs/pid_gains.json)")
    p.add_argument("--policy", help="policy file (default experiments/results/policies/rl_full.msgpack if present)")
    p.add_argument("--no-policy", action="store_true", help="PID rows only")

    p = sub.add_parser("tune-pid", help="search PID gains per velocity cap, write gains, Table I PID rows, figure")
    _common(p)
    p.add_argument("--preset", default="auto", help="cpu, gpu, smoke or auto")
    p.add_argument("--out-dir", help="write gains/table/figure here instead of the committed places")
    p = sub.add_parser("ablation", help="train the Table II conditions (RL on PID inputs), write table2.json")
    _common(p)
    p.add_argument("--hypothesis", default="all",
                   help="H1, H2, H3 or all (Table II), or obs: the observation-subset "
                        "ablation (table3.json, beyond the paper); see ablation.py")
    p.add_argument("--preset", default="auto", help="cpu, gpu, smoke or auto")
    p.add_argument("--steps", type=int, help="env steps per seed")
    p.add_argument("--seeds", type=int, help="seeds per condition (vmapped)")
    p.add_argument("--out-dir", help="write table2.json and the figure here (default: experiments/results "
                                      "for the gpu preset, runs/ablation_<preset> otherwise)")
    p.add_argument("--no-reuse", action="store_true",
                   help="obs: train the full-obs subset even when table1.json holds the identical run")

    p = sub.add_parser("lqr", help="identify a linear model, design LQR per cap, write table3.json rows")
    _common(p)
    p.add_argument("--preset", default="auto", help="cpu, gpu, smoke or auto")
    p.add_argument("--out-dir", help="write gains/table/figure here instead of the committed places")

    p = sub.add_parser("robustness", help="RL, PID and LQR under goal changes, impulses, plant "
                                          "changes, noise and latency -> table4.json + heat map")
    _common(p)
    p.add_argument("--preset", default="auto", help="full or gpu (1000 episodes x 10 s), cpu (50), smoke (2 x 0.5 s) or auto")
    p.add_argument("--conditions", help="comma-separated subset of condition names (default all)")
    p.add_argument("--policy", help="RL policy file (default experiments/results/policies/rl_full.msgpack)")
    p.add_argument("--pid-gains", help="PID gains file (default experiments/configs/pid_gains.json)")
    p.add_argument("--lqr-gains", help="LQR gains file (default experiments/configs/lqr_gains.json)")
    p.add_argument("--out-dir", help="write table4.json and the heat map here (default: "
                                      "experiments/results for full and gpu, runs/robustness_<preset> otherwise)")

    p = sub.add_parser("report", help="regenerate experiments/results/REPORT.md from the result files")
    _common(p)
    p.add_argument("--results-dir", help="folder with table1.json/table2.json (default experiments/results)")

    p = sub.add_parser("bench", help="throughput, compile time, time to solve, eval time, memory -> JSON")
    _common(p)
    p.add_argument("--preset", default="auto", help="cpu, gpu or auto")
    p.add_argument("--no-solve", action="store_true", help="skip the time-to-solve runs")
    p.add_argument("--eval-only", action="store_true",
                   help="only the evaluation timing (JSON tag 'eval' unless --tag)")
    p.add_argument("--solve-only", action="store_true",
                   help="only the time-to-solve runs (gpu preset; JSON tag 'solve' unless --tag)")
    p.add_argument("--overlap-compile", choices=("auto", "on", "off"), default="auto",
                   help="time to solve: compile the evaluator beside the first training call "
                        "(auto: on for an accelerator)")
    p.add_argument("--tag", default="", help="suffix of the JSON file name (a variant's label)")
    return parser


def _settings(args) -> Settings:
    s = Settings()
    train_overrides = [o for o in args.overrides if o.startswith("train.")]
    s = apply_overrides(s, [o for o in args.overrides if not o.startswith("train.")])
    task = s.task
    if getattr(args, "obs", None):
        task = dataclasses.replace(task, obs_mode=args.obs)
    if getattr(args, "v_max", _UNSET) is not _UNSET:
        task = dataclasses.replace(task, v_max=args.v_max)
    if args.goal is not None:
        task = dataclasses.replace(task, p_g=args.goal)
    physics = s.physics
    if args.mjcf:
        physics = dataclasses.replace(physics, mjcf_path=str(Path(args.mjcf)))
    ev = s.eval if args.episodes is None else dataclasses.replace(s.eval, episodes=args.episodes)
    s = dataclasses.replace(s, task=task, physics=physics, eval=ev)
    s.env.validate()
    s.eval.validate()
    args.train_overrides = train_overrides
    return s


def _preset(name: str, known) -> str:
    if name == "auto":
        import jax
        name = "gpu" if jax.default_backend() == "gpu" else "cpu"
    if name not in known:
        raise ConfigError(f"unknown preset {name!r}: choose one of {sorted(known)} or auto")
    return name


def cmd_train(args, s: Settings) -> None:
    from . import results, rpo, trainer
    if args.resume and args.fresh:
        raise ConfigError("--resume and --fresh exclude each other: continue a run or start over")
    preset = _preset(args.preset, rpo.PRESETS)
    cfg = rpo.PRESETS[preset]
    task = s.task
    if args.v_max is _UNSET and not any(o.startswith("task.v_max") for o in args.overrides):
        task = dataclasses.replace(task, v_max=RL_DEFAULT_V_MAX)
    env_cfg = dataclasses.replace(s.env, task=task).validate()
    if args.steps is not None:
        cfg = dataclasses.replace(cfg, total_env_steps=args.steps)
    if args.seeds is not None:
        cfg = dataclasses.replace(cfg, num_seeds=args.seeds)
    cfg = apply_overrides(cfg, [o[len("train."):] for o in args.train_overrides]).validate()
    name = f"rl_{task.obs_mode}"
    run_dir = Path(args.run_dir) if args.run_dir else trainer.RUNS_DIR / f"train_{preset}_{name}"
    write = args.write_results
    out = trainer.run(
        env_cfg, cfg, s.eval, run_dir, resume=args.resume, fresh=args.fresh,
        table=results.RESULTS_DIR / "table1.json" if write else run_dir / "table1.json",
        policy_path=(trainer.POLICY_DIR if write else run_dir) / f"{name}.msgpack",
        curve_path=(results.RESULTS_DIR if write else run_dir) / f"{name}_learning_curve.png",
        timeseries_path=(results.RESULTS_DIR / "rl_timeseries.png") if write else run_dir / "rl_timeseries.png",
        stop_after_calls=args.stop_after_calls)
    if out.get("stopped"):
        return
    prov = out["provenance"]
    print(f"done: {prov['wall_s']:.0f} s in all (training {prov['train_wall_s']:.0f} s, first call "
          f"with compile {prov['compile_s']:.0f} s, evaluation {prov['eval_wall_s']:.0f} s); "
          f"results in {'experiments/results' if write else run_dir}")


# The velocity cap of the full-observation RL row (Table I). The paper does not say
# whether its RL had one; PID fails at this cap, so beating PID here is not a cap effect.
RL_DEFAULT_V_MAX = 0.5


def cmd_eval(args, s: Settings) -> None:
    from . import results, trainer, tune
    gains = tune.load_gains(Path(args.pid_gains) if args.pid_gains else tune.GAINS_PATH)
    rows, _ = tune.pid_rows(s.env, gains, s.eval)
    policy = Path(args.policy) if args.policy else trainer.POLICY_DIR / "rl_full.msgpack"
    if not args.no_policy and (args.policy or policy.exists()):
        from .evaluate import evaluate, summarize
        env, ctrl, params, seeds, meta = trainer.load_policy(policy)
        per_ep, _ = evaluate(env, ctrl, params, s.eval, batch_params=True)
        per_seed = [summarize({k: v[i] for k, v in per_ep.items()}) for i in range(len(seeds))]
        rows.insert(0, results.make_row(trainer.rl_row_name(env.cfg.task), "rl",
                                        env.cfg.task.obs_mode, env.cfg.task.v_max, seeds, per_seed))
    print(f"evaluation set: {s.eval.episodes} episodes x {s.eval.duration_s:g} s, seed {s.eval.seed}, "
          f"p_g = {s.task.p_g} m")
    print(results.format_table(rows))


def cmd_tune(args, s: Settings) -> None:
    from . import tune
    preset = _preset(args.preset, tune.PRESETS)
    kw = {}
    if args.out_dir:
        out = Path(args.out_dir)
        kw = dict(gains_path=out / "pid_gains.json", table_path=out / "table1.json",
                  fig_path=out / "pid_timeseries.png")
    tune.run(preset, s.env, s.eval, **kw)


def cmd_ablation(args, s: Settings) -> None:
    from . import ablation, results, rpo, trainer
    conditions = ablation.conditions_for(args.hypothesis)
    preset = _preset(args.preset, rpo.PRESETS)
    cfg = rpo.PRESETS[preset]
    if args.steps is not None:
        cfg = dataclasses.replace(cfg, total_env_steps=args.steps)
    if args.seeds is not None:
        cfg = dataclasses.replace(cfg, num_seeds=args.seeds)
    cfg = apply_overrides(cfg, [o[len("train."):] for o in args.train_overrides]).validate()
    out = Path(args.out_dir) if args.out_dir else (
        results.RESULTS_DIR if preset == "gpu" else trainer.RUNS_DIR / f"ablation_{preset}")
    if args.hypothesis == "obs":
        ablation.run(conditions, s.env, cfg, s.eval, out / "table3.json", None,
                     trainer.RUNS_DIR / f"obs_ablation_{preset}", table_name="table3",
                     bar_path=out / "obs_ablation.png",
                     reuse_from=None if args.no_reuse else results.RESULTS_DIR / "table1.json")
    else:
        ablation.run(conditions, s.env, cfg, s.eval, out / "table2.json",
                     out / "ablation_timeseries.png", trainer.RUNS_DIR / f"ablation_{preset}")


def cmd_lqr(args, s: Settings) -> None:
    from . import linear, results
    preset = _preset(args.preset, linear.PRESETS)
    kw = {"fig_path": results.RESULTS_DIR / "lqr_timeseries.png"}
    if args.out_dir:
        out = Path(args.out_dir)
        kw = dict(gains_path=out / "lqr_gains.json", table_path=out / "table3.json",
                  fig_path=out / "lqr_timeseries.png")
    linear.run(preset, s.env, s.eval, **kw)


# "full" is the evaluation protocol on any device (the gpu preset's size).
ROBUSTNESS_PRESETS = {"gpu": (1000, 10.0), "full": (1000, 10.0), "cpu": (50, 10.0),
                      "smoke": (2, 0.5)}


def cmd_robustness(args, s: Settings) -> None:
    from . import linear, results, robustness, trainer, tune
    preset = _preset(args.preset, ROBUSTNESS_PRESETS)
    episodes, duration = ROBUSTNESS_PRESETS[preset]
    ev = dataclasses.replace(s.eval, duration_s=duration,
                             episodes=episodes if args.episodes is None else args.episodes)
    conds = robustness.CONDITIONS
    if args.conditions:
        known = {c.name: c for c in conds}
        names = [n.strip() for n in args.conditions.split(",")]
        bad = [n for n in names if n not in known]
        if bad:
            raise ConfigError(f"unknown robustness condition(s) {bad}: choose from {list(known)}")
        conds = tuple(known[n] for n in names)
    out = Path(args.out_dir) if args.out_dir else (
        results.RESULTS_DIR if preset in ("gpu", "full") else trainer.RUNS_DIR / f"robustness_{preset}")
    robustness.run(s.env, ev, out / "table4.json", out / "robustness_sr.png",
                   Path(args.policy) if args.policy else trainer.POLICY_DIR / "rl_full.msgpack",
                   Path(args.pid_gains) if args.pid_gains else tune.GAINS_PATH,
                   Path(args.lqr_gains) if args.lqr_gains else linear.GAINS_PATH, conds)


def cmd_report(args, s: Settings) -> None:
    from . import report, results
    from .config import REPO_ROOT
    if args.results_dir:
        path = report.write(Path(args.results_dir))
    else:  # the committed results also refresh the README's tables
        path = report.write(results.RESULTS_DIR, readme=REPO_ROOT / "README.md")
    print(path.read_text())


BENCH_SIZES = {"cpu": (256, 1024, 4096),
               "gpu": (256, 1024, 4096, 16384, 65536, 262144, 524288)}


def cmd_bench(args, s: Settings) -> None:
    from . import bench, rpo
    preset = _preset(args.preset, BENCH_SIZES)
    train_cfg = rpo.PRESETS[preset]
    solve = None
    if preset == "gpu" and not args.no_solve:
        solve = dataclasses.replace(train_cfg, eval_episodes=s.eval.episodes,
                                    iterations_per_call=5, total_env_steps=40_000_000,
                                    checkpoint_every=1000)
    if args.tag and not args.tag.replace("_", "").replace("-", "").isalnum():
        raise ConfigError(f"--tag must be letters, digits, '-' or '_', got {args.tag!r}")
    if args.solve_only and solve is None:
        raise ConfigError("--solve-only needs the gpu preset and no --no-solve "
                          "(time to solve is measured on the GPU only)")
    tag = args.tag or ("solve" if args.solve_only else "eval" if args.eval_only else "")
    bench.run(BENCH_SIZES[preset], train_cfg, solve, s.eval, s.env, tag=tag,
              solve_only=args.solve_only, eval_only=args.eval_only,
              overlap_compile={"auto": None, "on": True, "off": False}[args.overlap_compile])


COMMANDS = {"train": cmd_train, "eval": cmd_eval, "tune-pid": cmd_tune, "bench": cmd_bench,
            "ablation": cmd_ablation, "report": cmd_report, "lqr": cmd_lqr,
            "robustness": cmd_robustness}


def main(argv=None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    from .results import git_commit
    git_commit()  # the commit of the code that runs, read before the work starts
    try:
        settings = _settings(args)
        COMMANDS[args.command](args, settings)
    except ConfigError as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("interrupted: checkpoints written so far are kept; continue with --resume",
              file=sys.stderr)
        return 130
    return 0
