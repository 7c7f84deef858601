"""See it: videos of rollouts (``render``) and MuJoCo's viewer with a controller in the loop (``view``).

A video is made in three steps, each a plain function of arrays:

1. :func:`trajectory`: one controller's rollout through ``evaluate.rollouts`` (the
   evaluation's own code, so the video shows exactly what the metrics measured) with the
   qpos trace kept;
2. :func:`frames`: the qpos trace drawn by ``mujoco.Renderer`` headless (EGL), with the
   goal marked on the beam, and :func:`with_error_strip`: e(t) drawn under the frames;
3. :func:`side_by_side` and :func:`write_mp4` / :func:`write_gif` (mediapy with the ffmpeg
   binary that ships in the imageio-ffmpeg wheel).

Headless OpenGL: MuJoCo picks its GL backend from ``MUJOCO_GL`` when ``mujoco`` is first
imported, which in this package happens before this module loads. :func:`prepare_gl`
therefore sets ``MUJOCO_GL=egl`` (Linux, when the user set nothing) and makes MuJoCo read
it again, before the first context is created. With no usable GL the error is one line
naming what is missing (:data:`GL_HINT`).
"""

from __future__ import annotations

import dataclasses
import importlib
import os
import sys
import time
from pathlib import Path
from typing import Callable, Optional, Sequence

import jax
import jax.numpy as jnp
import mujoco
import numpy as np

from .config import ConfigError, EnvConfig, EvalConfig

GL_HINT = "install libegl1 and libgl1-mesa-dri (EGL)"
CONTROLLERS = ("rl", "pid", "lqr")
PID_CAP = 0.1  # the PID row shown beside RL (robustness.controllers: PID at 0.1)
LQR_CAP = 0.5  # LQR at the RL row's cap (cli.RL_DEFAULT_V_MAX), as robustness.controllers
VIDEO_FPS = 30  # MP4; the traces are at 60 Hz
GIF_FPS = 10  # GIF: a third of the frames at 3/4 size, so the file stays small (about 1 MB)
GIF_SCALE = 0.75


# ---- headless GL ---------------------------------------------------------------------------
def _gl_module():
    try:  # mujoco >= 4
        from mujoco.rendering.classic import gl_context
    except ImportError:  # older mujoco
        from mujoco import gl_context
    return gl_context


def prepare_gl() -> str:
    """Choose the GL backend before MuJoCo creates a context: EGL on Linux unless
    ``MUJOCO_GL`` says otherwise. Returns the backend's name ('' = MuJoCo's default)."""
    if sys.platform.startswith("linux"):
        os.environ.setdefault("MUJOCO_GL", "egl")
    backend = os.environ.get("MUJOCO_GL", "").lower()
    if backend == "egl":
        os.environ.setdefault("PYOPENGL_PLATFORM", "egl")
    want = {"egl": "mujoco.egl", "osmesa": "mujoco.osmesa"}.get(backend)
    gl = _gl_module()
    if want and getattr(getattr(gl, "GLContext", None), "__module__", "") != want:
        importlib.reload(gl)  # mujoco was imported before MUJOCO_GL was set: read it again
    return backend


def _gl_error(backend: str, err: Exception) -> ConfigError:
    """One line: what is missing (libEGL itself, or a driver that EGL can draw with)."""
    import ctypes.util
    first = (str(err).splitlines() or [type(err).__name__])[0]
    if backend == "egl" and (ctypes.util.find_library("EGL") is None or "no EGL library" in first):
        what = "libEGL.so.1 is missing"
    elif backend == "egl" and "EGL device display" in first:
        what = "EGL has no device to draw on (no Mesa software driver, no GPU driver)"
    else:
        what = f"MUJOCO_GL={backend or 'default'} failed ({first.split('. ')[0][:100]})"
    return ConfigError(f"no OpenGL: {what}; {GL_HINT}")


def make_renderer(mj_model: mujoco.MjModel, height: int, width: int) -> mujoco.Renderer:
    """A headless renderer, or a one-line ConfigError saying what is missing. Grows the
    model's offscreen buffer (a visual setting) to the size asked for."""
    backend = prepare_gl()
    vis = mj_model.vis.global_
    vis.offheight, vis.offwidth = max(vis.offheight, height), max(vis.offwidth, width)
    try:
        return mujoco.Renderer(mj_model, height, width)
    except Exception as err:  # ImportError, RuntimeError, GLError: no usable GL
        raise _gl_error(backend, err) from err


def check_gl() -> None:
    """Make one tiny context (``make install`` runs this to decide whether to install GL)."""
    model = mujoco.MjModel.from_xml_string("<mujoco><worldbody><geom size='1'/></worldbody></mujoco>")
    with make_renderer(model, 8, 8) as r:
        r.update_scene(mujoco.MjData(model))
        r.render()


# ---- frames ----------------------------------------------------------------------------------
def _mark_goal(scene: mujoco.MjvScene, data: mujoco.MjData, beam_body: int, p_g: float) -> None:
    """A green band across the beam at the goal (a scene-only geom, no physics)."""
    if scene.ngeom >= scene.maxgeom:
        return
    rot = data.xmat[beam_body].reshape(3, 3)
    pos = data.xpos[beam_body] + rot @ np.array([p_g, 0.0, 0.0])
    mujoco.mjv_initGeom(scene.geoms[scene.ngeom], mujoco.mjtGeom.mjGEOM_BOX,
                        np.array([0.005, 0.03, 0.012]), pos, rot.flatten(),
                        np.array([0.1, 0.85, 0.2, 1.0], np.float32))
    scene.ngeom += 1


def frames(mj_model: mujoco.MjModel, qpos: np.ndarray, camera: str = "side", height: int = 270,
           width: int = 480, goal: Optional[float] = None) -> np.ndarray:
    """RGB frames [T, height, width, 3] (uint8) of a qpos trace [T, nq] seen from ``camera``."""
    qpos = np.asarray(qpos, np.float64)
    if qpos.ndim != 2 or qpos.shape[1] != mj_model.nq:
        raise ConfigError(f"qpos trace must be [T, {mj_model.nq}], got {list(qpos.shape)}")
    if mujoco.mj_name2id(mj_model, mujoco.mjtObj.mjOBJ_CAMERA, camera) < 0:
        raise ConfigError(f"the MJCF has no camera {camera!r}")
    beam = mujoco.mj_name2id(mj_model, mujoco.mjtObj.mjOBJ_BODY, "beam")
    data = mujoco.MjData(mj_model)
    out = np.empty((len(qpos), height, width, 3), np.uint8)
    with make_renderer(mj_model, height, width) as r:
        for k, q in enumerate(qpos):
            data.qpos[:] = q
            mujoco.mj_fwdPosition(mj_model, data)  # bodies, tendon path, tracking cameras
            r.update_scene(data, camera=camera)
            if goal is not None:
                _mark_goal(r.scene, data, beam, goal)
            r.render(out=out[k])
    return out


def _strip_rasters(t: np.ndarray, e: np.ndarray, frame_t: np.ndarray, width: int, height: int,
                   label: str, band: float):
    """The e(t) plot drawn twice (curve in colour, curve in grey) and the pixel column of
    each frame's time: a frame's strip is the colour raster left of it, grey right of it.
    Two matplotlib draws in all, however many frames."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure
    fig = Figure(figsize=(width / 100, height / 100), dpi=100)
    canvas = FigureCanvasAgg(fig)
    ax = fig.add_axes((0.11, 0.26, 0.87, 0.58))
    ax.axhspan(-band, band, color="C2", alpha=0.2, lw=0)
    ax.axhline(0.0, color="k", lw=0.5)
    (line,) = ax.plot(t, e, color="C0", lw=1.5)
    lim = max(float(np.max(np.abs(e))), 2 * band) * 1.1
    ax.set(xlim=(t[0], t[-1]), ylim=(-lim, lim))
    ax.set_title(f"{label}: e(t) (m)", fontsize=8, loc="left", pad=2)
    ax.set_xlabel("t (s)", fontsize=7, labelpad=1)
    ax.tick_params(labelsize=6, pad=1)
    rasters = []
    for colour in ("C0", "0.8"):
        line.set_color(colour)
        canvas.draw()
        rasters.append(np.asarray(canvas.buffer_rgba())[..., :3].copy())
    cols = ax.transData.transform(np.stack([frame_t, np.zeros_like(frame_t)], 1))[:, 0]
    return rasters[0], rasters[1], np.clip(np.round(cols).astype(int), 0, width - 1)


def with_error_strip(video: np.ndarray, t: np.ndarray, e: np.ndarray, frame_t: np.ndarray,
                     label: str, strip_height: int = 110, band: float = 0.02) -> np.ndarray:
    """The frames [T, H, W, 3] (at times ``frame_t``) with the whole e(t) drawn under them,
    in colour up to each frame's time (a cursor marks it); ``band`` shades |e| <= the
    settling tolerance."""
    n, _, width, _ = video.shape
    if len(frame_t) != n:
        raise ConfigError(f"{n} frames but {len(frame_t)} frame times")
    colour, grey, cols = _strip_rasters(np.asarray(t), np.asarray(e), np.asarray(frame_t),
                                        width, strip_height, label, band)
    strips = np.repeat(grey[None], n, axis=0)
    for k, c in enumerate(cols):
        strips[k, :, :c] = colour[:, :c]
        strips[k, :, c] = (200, 30, 30)
    return np.concatenate([video, strips], axis=1)


def side_by_side(panels: Sequence[np.ndarray], gap: int = 4) -> np.ndarray:
    """Videos [T, H, W_i, 3] of equal T and H next to each other, a white gap between."""
    n, h = panels[0].shape[:2]
    if any(p.shape[:2] != (n, h) for p in panels):
        raise ConfigError("side_by_side needs videos of the same length and height")
    white = np.full((n, h, gap, 3), 255, np.uint8)
    parts = [panels[0]]
    for p in panels[1:]:
        parts += [white, p]
    return np.concatenate(parts, axis=2)


# ---- files -----------------------------------------------------------------------------------
def _mediapy():
    """mediapy, with the ffmpeg binary from the imageio-ffmpeg wheel unless one is on PATH."""
    import shutil

    import mediapy
    if shutil.which("ffmpeg") is None:
        import imageio_ffmpeg
        mediapy.set_ffmpeg(imageio_ffmpeg.get_ffmpeg_exe())
    return mediapy


def _even(video: np.ndarray) -> np.ndarray:
    """H.264 (yuv420p) needs even sides: pad one white row/column where odd."""
    _, h, w, _ = video.shape
    return np.pad(video, ((0, 0), (0, h % 2), (0, w % 2), (0, 0)), constant_values=255)


def _write_atomic(path: Path, write: Callable[[Path], None]) -> Path:
    """``write`` into a temporary file beside ``path`` (same suffix), then rename."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.stem}.{os.getpid()}.tmp{path.suffix}")
    try:
        write(tmp)
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)
    return path


def show(video: np.ndarray, fps: float = VIDEO_FPS, **kw):
    """The video inline in a notebook (mediapy)."""
    return _mediapy().show_video(video, fps=fps, **kw)


def write_mp4(path: Path, video: np.ndarray, fps: float = VIDEO_FPS) -> Path:
    media = _mediapy()
    return _write_atomic(path, lambda p: media.write_video(p, _even(video), fps=fps))


def write_gif(path: Path, video: np.ndarray, fps: float = GIF_FPS, scale: float = GIF_SCALE) -> Path:
    """A small GIF: ``scale`` times the size (the MP4 is the full-quality one)."""
    media = _mediapy()
    _, h, w, _ = video.shape
    small = media.resize_video(video, (max(2, int(h * scale)), max(2, int(w * scale))))
    return _write_atomic(path, lambda p: media.write_video(p, small, fps=fps, codec="gif"))


# ---- controllers and rollouts ------------------------------------------------------------------
@dataclasses.dataclass(frozen=True)
class Pick:
    """One controller to show: its table label, the controller, params (one run), cap."""

    label: str
    controller: object
    params: object
    v_max: Optional[float]


def pick_controller(name: str, env_cfg: EnvConfig, policy_path: Path, pid_gains_path: Path,
                    lqr_gains_path: Path) -> Pick:
    """Built as robustness.controllers builds them: RL from the committed policy (its first
    seed), PID with the committed gains at cap 0.1, LQR at the RL row's cap (0.5)."""
    from . import linear, trainer, tune
    from .control import lqr, pid
    if name == "rl":
        _, ctrl, params, seeds, meta = trainer.load_policy(policy_path)
        cap = meta["env"]["task"]["v_max"]
        first = jax.tree_util.tree_map(lambda x: x[0], params)
        return Pick(f"{trainer.row_name('full', cap)}, seed {seeds[0]}", ctrl, first, cap)
    if name == "pid":
        gains = tune.load_gains(pid_gains_path)
        if PID_CAP not in gains:
            raise ConfigError(f"{pid_gains_path} has no gains for v_max {PID_CAP}")
        return Pick(f"PID, v_max {PID_CAP:g}", pid.make_controller(env_cfg.task.dt),
                    gains[PID_CAP], PID_CAP)
    if name == "lqr":
        gains = linear.load_gains(lqr_gains_path)
        cap = LQR_CAP if LQR_CAP in gains else max(gains)
        return Pick(linear.row_name(cap), lqr.make_controller(), jnp.asarray(gains[cap]), cap)
    raise ConfigError(f"unknown controller {name!r}: choose from {', '.join(CONTROLLERS)}")


def full_env(env_cfg: EnvConfig):
    """Every controller runs in the full-observation env (each selects what it reads)."""
    from .env import BallBeamEnv
    task = dataclasses.replace(env_cfg.task, obs_mode="full")
    return BallBeamEnv(dataclasses.replace(env_cfg, task=task))


def trajectory(env, pick: Pick, p_b0: float, seconds: float, eval_cfg: EvalConfig = EvalConfig()):
    """(metrics, traces) of one episode from p_b0, the qpos trace included (evaluate.rollouts)."""
    from .evaluate import rollouts
    v_max = np.inf if pick.v_max is None else pick.v_max
    m, tr = rollouts(env, pick.controller, pick.params, [p_b0], seconds, v_max=v_max,
                     eval_cfg=eval_cfg, keep_qpos=True)
    return ({k: float(v[0]) for k, v in m.items()},
            {k: np.asarray(v[0]) for k, v in tr.items()})


def panel(env, label: str, traces: dict, every: int, camera: str, height: int, width: int,
          band: float) -> np.ndarray:
    """One controller's video: every ``every``-th sample rendered, e(t) under it."""
    idx = np.arange(0, len(traces["e"]), every)
    video = frames(env.mj_model, traces["qpos"][idx], camera, height, width,
                   goal=env.cfg.task.p_g)
    t = np.arange(len(traces["e"])) * env.cfg.task.dt
    return with_error_strip(video, t, traces["e"], t[idx], label, band=band)


def render_video(names: Sequence[str], env_cfg: EnvConfig, eval_cfg: EvalConfig, p_b0: float,
                 seconds: float, out: Path, policy_path: Path, pid_gains_path: Path,
                 lqr_gains_path: Path, camera: str = "side", size=(480, 270), log=print):
    """Render each controller from the same start, side by side; write ``out`` (MP4) and
    the GIF beside it. Returns (mp4 path, gif path, {label: metrics})."""
    env = full_env(env_cfg)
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


# ---- the interactive viewer: a controller in the loop -----------------------------------------
class ControllerLoop:
    """The env stepped by a controller, one 60 Hz step per call, mirrored into an MjData
    that a viewer draws. No display needed: ``view`` only adds the window and the pacing.
    The episode restarts from p_b0 when it terminates or after ``seconds``."""

    def __init__(self, env, pick: Pick, p_b0: float, seconds: float = 10.0,
                 env_step: Optional[Callable] = None):
        self.env, self.pick, self.p_b0 = env, pick, float(p_b0)
        self.max_steps = max(1, int(round(seconds * env.cfg.task.high_level_hz)))
        self.data = mujoco.MjData(env.mj_model)
        # Two jitted functions, so a caller that already compiled env.step passes it in.
        self._env_step = jax.jit(env.step) if env_step is None else env_step
        self._act = jax.jit(pick.controller.act)
        self.reset()

    def reset(self) -> None:
        v_max = np.inf if self.pick.v_max is None else self.pick.v_max
        self.state = self.env.reset_to(self.p_b0).replace(v_max=jnp.float32(v_max))
        self.cstate = self.pick.controller.init(self.pick.params, self.state.full_obs)
        self.episodes = getattr(self, "episodes", -1) + 1
        self.sync()

    def step(self) -> None:
        if bool(self.state.done) or int(self.state.t) >= self.max_steps:
            self.reset()
            return
        action, self.cstate = self._act(self.pick.params, self.cstate, self.state.full_obs)
        self.state = self._env_step(self.state, action)
        self.sync()

    def sync(self) -> None:
        """Copy the MJX state into the MjData the viewer draws (positions are enough)."""
        self.data.qpos[:] = np.asarray(self.state.data.qpos)
        self.data.qvel[:] = np.asarray(self.state.data.qvel)
        mujoco.mj_fwdPosition(self.env.mj_model, self.data)


def require_display() -> None:
    """MuJoCo's viewer (GLFW) ends the whole process when it finds no display: refuse first."""
    no_display = not (os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))
    if sys.platform.startswith("linux") and no_display:
        raise ConfigError("view needs a desktop display (DISPLAY is not set); on a headless "
                          "machine use `render`")


def view(loop: ControllerLoop, launch: Optional[Callable] = None, max_steps: Optional[int] = None,
         realtime: bool = True) -> int:
    """Run ``loop`` in MuJoCo's passive viewer until its window closes (or ``max_steps``).
    ``launch`` defaults to ``mujoco.viewer.launch_passive``; returns the steps taken."""
    if launch is None:
        require_display()
        import mujoco.viewer
        launch = mujoco.viewer.launch_passive
    dt = loop.env.cfg.task.dt
    steps = 0
    try:
        handle = launch(loop.env.mj_model, loop.data)
    except Exception as err:  # no display, no GLFW
        first = (str(err).splitlines() or [type(err).__name__])[0]
        raise ConfigError(f"cannot open MuJoCo's viewer ({first[:120]}): it needs a desktop "
                          "display; for a headless machine use `render`") from err
    with handle:
        while handle.is_running() and (max_steps is None or steps < max_steps):
            t0 = time.perf_counter()
            with handle.lock():
                loop.step()
            handle.sync()
            steps += 1
            if realtime:
                time.sleep(max(0.0, dt - (time.perf_counter() - t0)))
    return steps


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
    from . import linear, trainer, tune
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
    paths = (Path(args.policy) if args.policy else trainer.POLICY_DIR / "rl_full.msgpack",
             Path(args.pid_gains) if args.pid_gains else tune.GAINS_PATH,
             Path(args.lqr_gains) if args.lqr_gains else linear.GAINS_PATH)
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
    from .trainer import RUNS_DIR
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
    print(f"wrote {mp4} ({mp4.stat().st_size / 1e6:.1f} MB) and {gif} "
          f"({gif.stat().st_size / 1e6:.1f} MB)")


def cmd_view(args, settings) -> None:
    names, p_b0, seconds, paths = _parsed(args, settings)
    if len(names) != 1:
        raise ConfigError("view shows one controller: --controller rl, pid or lqr")
    require_display()
    env = full_env(settings.env)
    loop = ControllerLoop(env, pick_controller(names[0], settings.env, *paths), p_b0, seconds)
    print(f"viewer: {loop.pick.label} from p_b = {p_b0} m, restarting every {seconds:g} s "
          "(the first step compiles for a while); close the window to stop")
    view(loop)
