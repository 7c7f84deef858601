"""``make video`` and ``python -m ballbeam_mjx render|view``: the committed controllers
(design.controllers.suite, the robustness suite's three: RL from the committed policy's
first seed, PID at its cap, LQR at the RL row's cap) rolled out from one start and drawn
with the library's renderer (ballbeam_mjx/render.py), side by side, e(t) under the
frames; or stepped live in MuJoCo's viewer.
"""

from __future__ import annotations

import os
import time
from pathlib import Path
from typing import Sequence

import jax
import mujoco
import numpy as np

from .. import registry
from ..cap import VelocityCap
from ..config import ConfigError, EnvConfig, EvalConfig, shown
from ..design import controllers
from ..design.envs import full_env
from ..design.lqr_design import GAINS_PATH as LQR_GAINS_PATH
from ..design.pid_search import GAINS_PATH as PID_GAINS_PATH
from ..evaluate import rollouts
from ..render import (GIF_FPS, VIDEO_FPS, ControllerLoop, Pick, panel, prepare_gl,
                      require_display, side_by_side, view, write_gif, write_mp4)
from ..results import RUNS_DIR

CONTROLLERS = tuple(e.name for e in registry.entries(registry.ROBUSTNESS))  # the suite's


def pick_controller(name: str, env_cfg: EnvConfig, policy_path: Path, pid_gains_path: Path,
                    lqr_gains_path: Path) -> Pick:
    """One of design.controllers.suite (RL: its first seed), by name."""
    if name not in CONTROLLERS:
        raise ConfigError(f"unknown controller {name!r}: choose from {', '.join(CONTROLLERS)}")
    files = {"pid": pid_gains_path, "lqr": lqr_gains_path}
    loaded = controllers.load(registry.ROBUSTNESS, policy_path, files)
    key, ctrl, params, cap, seeds = next(m for m in controllers.suite(env_cfg, loaded)
                                         if m.key.controller == name)
    label = key.label
    if seeds is not None:
        params = jax.tree_util.tree_map(lambda x: x[0], params)
        label = f"{label}, seed {seeds[0]}"
    return Pick(label, ctrl, params, cap)


def video_env(env_cfg: EnvConfig):
    """Every controller runs in the full-observation env (each selects what it reads), at
    the settings' own cap (each trajectory sets its controller's)."""
    return full_env(env_cfg)


def trajectory(env, pick: Pick, p_b0: float, seconds: float, eval_cfg: EvalConfig = EvalConfig()):
    """(metrics, traces) of one episode from p_b0, the qpos trace included (evaluate.rollouts)."""
    v_max = VelocityCap.parse(pick.v_max).limit
    m, tr = rollouts(env, pick.controller, pick.params, [p_b0], seconds, v_max=v_max,
                     eval_cfg=eval_cfg, keep_qpos=True)
    return ({k: float(v[0]) for k, v in m.items()},
            {k: np.asarray(v[0]) for k, v in tr.items()})


def render_video(names: Sequence[str], env_cfg: EnvConfig, eval_cfg: EvalConfig, p_b0: float,
                 seconds: float, out: Path, policy_path: Path, pid_gains_path: Path,
                 lqr_gains_path: Path, camera: str = "side", size=(480, 270), log=print):
    """Render each controller from the same start, side by side; write ``out`` (MP4) and
    the GIF beside it. Returns (mp4 path, gif path, {label: metrics})."""
    env = video_env(env_cfg)
    if mujoco.mj_name2id(env.mj_model, mujoco.mjtObj.mjOBJ_CAMERA, camera) < 0:
        raise ConfigError(f"the MJCF has no camera {camera!r} (assets/mjcf/drone_ballbeam.xml "
                          "has side and track)")
    width, height = size
    every = max(1, int(round(env.cfg.task.high_level_hz / VIDEO_FPS)))
    panels, summary = [], {}
    for name in names:
        t0 = time.time()
        pick = pick_controller(name, env_cfg, policy_path, pid_gains_path, lqr_gains_path)
        metrics, traces = trajectory(env, pick, p_b0, seconds, eval_cfg)
        t1 = time.time()
        panels.append(panel(env, pick.label, traces, every, camera, height, width,
                            eval_cfg.settle_tol))
        summary[pick.label] = metrics
        log(f"  {pick.label}: |e| at {seconds:g} s = {metrics['SE_mm']:.1f} mm, "
            f"terminated {bool(metrics['FR'])} (rollout {t1 - t0:.1f} s, "
            f"{len(panels[-1])} frames {time.time() - t1:.1f} s)")
    video = side_by_side(panels)
    mp4 = write_mp4(Path(out).with_suffix(".mp4"), video, fps=env.cfg.task.high_level_hz / every)
    gif = write_gif(mp4.with_suffix(".gif"), video[::max(1, int(round(VIDEO_FPS / GIF_FPS)))])
    return mp4, gif, summary


# ---- command line (wired into cli.py by add_parser) ----------------------------------------------
def add_parser(sub, common) -> None:
    """``render`` and ``view``: each with the shared options (``common``) and its own."""
    p = sub.add_parser("render", help="MP4 + GIF of controllers from one start (headless "
                                      "mujoco.Renderer), side by side, e(t) under the frames")
    common(p)
    _controller_args(p, "rl, pid or lqr; a comma list (rl,pid) renders them side by side")
    p.add_argument("--out", help="MP4 path; the GIF is written beside it "
                                 "(default runs/video/<controllers>.mp4)")
    p.add_argument("--camera", default="side", help="MJCF camera: side or track (follows the ball)")
    p.add_argument("--size", default="480x270", help="one panel's WIDTHxHEIGHT in pixels")
    p.set_defaults(func=cmd_render)

    p = sub.add_parser("view", help="MuJoCo's interactive viewer with a controller in the loop "
                                    "(needs a desktop display)")
    common(p)
    _controller_args(p, "rl, pid or lqr")
    p.set_defaults(func=cmd_view)


def _controller_args(p, what: str) -> None:
    p.add_argument("--controller", default="pid", help=what)
    p.add_argument("--start", type=float, default=0.15, help="initial ball position p_b, m (default 0.15)")
    p.add_argument("--seconds", type=float, default=10.0, help="episode length in s (default 10)")
    p.add_argument("--policy", help="RL policy file (default experiments/results/policies/rl_full.msgpack)")
    p.add_argument("--pid-gains", help="PID gains file (default experiments/configs/pid_gains.json)")
    p.add_argument("--lqr-gains", help="LQR gains file (default experiments/configs/lqr_gains.json)")


def _parsed(args, settings):
    """(controller names, p_b0, seconds, gain/policy paths), checked: bad values are one line."""
    names = [n.strip() for n in args.controller.split(",") if n.strip()]
    bad = [n for n in names if n not in CONTROLLERS]
    if not names or bad:
        raise ConfigError(f"--controller: unknown {bad or args.controller!r}; choose from "
                          f"{', '.join(CONTROLLERS)} (comma-separated for side by side)")
    length = settings.env.physics.beam_length
    if not 0.0 < args.start < length:
        raise ConfigError(f"--start {args.start} is off the beam (0, {length:g}) m")
    if not 0.0 < args.seconds <= 120.0:
        raise ConfigError(f"--seconds must be in (0, 120], got {args.seconds}")
    paths = (Path(args.policy) if args.policy else controllers.POLICY_PATH,
             Path(args.pid_gains) if args.pid_gains else PID_GAINS_PATH,
             Path(args.lqr_gains) if args.lqr_gains else LQR_GAINS_PATH)
    return names, args.start, args.seconds, paths


def _size(text: str) -> tuple[int, int]:
    try:
        w, h = (int(x) for x in text.lower().split("x"))
    except ValueError:
        raise ConfigError(f"--size must be WIDTHxHEIGHT, e.g. 480x270, got {text!r}") from None
    if not (16 <= w <= 1280 and 16 <= h <= 720):
        raise ConfigError(f"--size {text}: width 16..1280 and height 16..720 pixels")
    return w, h


def cmd_render(args, settings) -> None:
    names, p_b0, seconds, paths = _parsed(args, settings)
    out = Path(args.out) if args.out else RUNS_DIR / "video" / f"{'_vs_'.join(names)}.mp4"
    if out.suffix.lower() not in (".mp4", ""):
        raise ConfigError(f"--out {out}: an .mp4 path (the GIF goes beside it)")
    size = _size(args.size)
    prepare_gl()
    print(f"rendering {', '.join(names)} from p_b = {p_b0} m for {seconds:g} s "
          f"(camera {args.camera}, MUJOCO_GL={os.environ.get('MUJOCO_GL', '')})")
    mp4, gif, _ = render_video(names, settings.env, settings.eval, p_b0, seconds, out, *paths,
                               camera=args.camera, size=size)
    print(f"wrote {shown(mp4)} ({mp4.stat().st_size / 1e6:.1f} MB) and {shown(gif)} "
          f"({gif.stat().st_size / 1e6:.1f} MB)")


def cmd_view(args, settings) -> None:
    names, p_b0, seconds, paths = _parsed(args, settings)
    if len(names) != 1:
        raise ConfigError("view shows one controller: --controller rl, pid or lqr")
    require_display()
    env = video_env(settings.env)
    loop = ControllerLoop(env, pick_controller(names[0], settings.env, *paths), p_b0, seconds)
    print(f"viewer: {loop.pick.label} from p_b = {p_b0} m, restarting every {seconds:g} s "
          "(the first step compiles for a while); close the window to stop")
    view(loop)
