"""See it: videos of rollouts and MuJoCo's viewer with a controller in the loop.

A video is made in three steps, each a plain function of arrays (experiments/video.py
runs them for the committed controllers: ``make video``):

1. a rollout through ``evaluate.rollouts`` (the evaluation's own code, so the video shows
   exactly what the metrics measured) with the qpos trace kept;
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

import ctypes.util
import dataclasses
import importlib
import os
import shutil
import sys
import time
from pathlib import Path
from typing import Callable, Optional, Sequence

import jax
import jax.numpy as jnp
import mujoco
import numpy as np

from .cap import VelocityCap
from .config import ConfigError

GL_HINT = "install libegl1 and libgl1-mesa-dri (EGL)"
VIDEO_FPS = 30  # MP4; the traces are at 60 Hz
GIF_FPS = 10  # GIF: a third of the frames at 3/4 size, so the file stays small (about 1 MB)
GIF_SCALE = 0.75


# ---- headless GL ---------------------------------------------------------------------------
def _gl_module():
    """MuJoCo's GL context module, imported when first needed: it reads MUJOCO_GL, which
    :func:`prepare_gl` sets first."""
    try:
        from mujoco.rendering.classic import gl_context  # lazy (see above); mujoco >= 4
    except ImportError:
        from mujoco import gl_context  # lazy (see above); older mujoco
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
    # lazy: matplotlib takes most of a second to import, and only a video's strip draws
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
    import mediapy  # lazy: only writing a video file needs it
    if shutil.which("ffmpeg") is None:
        import imageio_ffmpeg  # lazy: the wheel's ffmpeg, only where none is on PATH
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


def panel(env, label: str, traces: dict, every: int, camera: str, height: int, width: int,
          band: float) -> np.ndarray:
    """One controller's video: every ``every``-th sample rendered, e(t) under it."""
    idx = np.arange(0, len(traces["e"]), every)
    video = frames(env.mj_model, traces["qpos"][idx], camera, height, width,
                   goal=env.cfg.task.p_g)
    t = np.arange(len(traces["e"])) * env.cfg.task.dt
    return with_error_strip(video, t, traces["e"], t[idx], label, band=band)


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
        v_max = VelocityCap.parse(self.pick.v_max).limit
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
        import mujoco.viewer  # lazy: the viewer needs a display, checked just above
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
