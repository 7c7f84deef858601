"""Rendering on the CPU (Mesa EGL): frames change and show the ball where it is, e(t) is
drawn under them, rollouts keep qpos, videos are written, the viewer loop runs with no
display, and a machine without GL gets a one-line error.

Two JAX compiles of the env step in all (one rollout; the viewer loop reuses conftest's
jitted step); the frames themselves are drawn from qpos set by hand.
"""

from __future__ import annotations

import argparse
import contextlib
import ctypes.util
import types

import imageio_ffmpeg
import jax
import mujoco
import numpy as np
import pytest
from PIL import Image

from ballbeam_mjx import cli, render
from ballbeam_mjx.design import lqr_design, pid_search
from ballbeam_mjx.experiments import video
from ballbeam_mjx.config import ConfigError, EnvConfig, PhysicsConfig
from ballbeam_mjx.evaluate import TRACE_KEYS, rollout
from ballbeam_mjx.model import load_mjmodel

H, W = 144, 256


@pytest.fixture(scope="module")
def model():
    return load_mjmodel(PhysicsConfig())


@pytest.fixture(scope="module")
def pid_pick():
    from ballbeam_mjx.results import POLICY_DIR
    return video.pick_controller("pid", EnvConfig(), POLICY_DIR / "rl_full.msgpack",
                                 pid_search.GAINS_PATH, lqr_design.GAINS_PATH)


def ball_qpos(mj_model, idx, positions):
    qpos = np.tile(mj_model.qpos0, (len(positions), 1))
    qpos[:, idx.ball_qpos] = positions
    return qpos


def project(mj_model, qpos, camera, point_body):
    """Pixel (row, col) of a body's centre in a camera's image (pinhole, MuJoCo's fovy)."""
    data = mujoco.MjData(mj_model)
    data.qpos[:] = qpos
    mujoco.mj_fwdPosition(mj_model, data)
    cam = mujoco.mj_name2id(mj_model, mujoco.mjtObj.mjOBJ_CAMERA, camera)
    rel = data.cam_xmat[cam].reshape(3, 3).T @ (data.xpos[point_body] - data.cam_xpos[cam])
    f = (H / 2) / np.tan(np.deg2rad(mj_model.cam_fovy[cam]) / 2)
    return H / 2 - f * rel[1] / -rel[2], W / 2 + f * rel[0] / -rel[2]


def red_centroid(frame):
    r, g, b = (frame[..., i].astype(int) for i in range(3))
    mask = (r > 100) & (r > 2 * g) & (r > 2 * b)
    assert mask.sum() > 5, "no ball-coloured pixels in the frame"
    rows, cols = np.nonzero(mask)
    return rows.mean(), cols.mean()


def test_frames_change_and_show_the_ball_where_it_is(model):
    m, idx = model
    positions = (0.2, 0.5, 0.8)
    qpos = ball_qpos(m, idx, positions)
    side = render.frames(m, qpos, "side", H, W, goal=0.5)
    assert side.shape == (3, H, W, 3) and side.dtype == np.uint8
    assert all(np.abs(side[i].astype(int) - side[i + 1]).sum() > 0 for i in range(2))
    ball = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, "ball")
    centres = []
    for k in range(3):
        want = project(m, qpos[k], "side", ball)
        got = red_centroid(side[k])
        assert abs(got[0] - want[0]) < 4 and abs(got[1] - want[1]) < 4, (got, want)
        centres.append(got[1])
    assert centres[0] < centres[1] < centres[2]  # the ball moves right on the side view
    # The tracking camera follows the ball: it stays put in the image while the scene moves.
    track = render.frames(m, qpos, "track", H, W)
    spots = np.array([red_centroid(f) for f in track])
    assert np.ptp(spots, axis=0).max() < 3
    assert np.abs(track[0].astype(int) - track[2]).sum() > 0


def test_error_strip_fills_in_over_time():
    n, t = 5, np.linspace(0.0, 2.0, 121)
    e = -0.3 * np.exp(-2 * t)
    video = np.zeros((n, 40, 200, 3), np.uint8)
    out = render.with_error_strip(video, t, e, t[::30], "PID", strip_height=80)
    assert out.shape == (n, 120, 200, 3) and (out[:, :40] == 0).all()
    blue = [(np.abs(f[40:].astype(int) - (31, 119, 180)).sum(-1) < 60).sum() for f in out]
    assert blue[0] < blue[2] < blue[4]  # e(t) in colour up to each frame's time
    both = render.side_by_side([out, out])
    assert both.shape == (n, 120, 404, 3)


def test_rollout_keeps_qpos_and_video_files(env, pid_pick, tmp_path):
    # Default traces are exactly the old ones (traced, not compiled).
    state0 = env.reset_to(0.3)
    shapes = jax.eval_shape(lambda s: rollout(env, pid_pick.controller, pid_pick.params, s, 3,
                                              True)[1], state0)
    assert set(shapes) == set(TRACE_KEYS)
    metrics, tr = video.trajectory(env, pid_pick, 0.3, 0.5)
    n = 31
    assert tr["qpos"].shape == (n, env.mj_model.nq)
    np.testing.assert_allclose(tr["qpos"][:, env.idx.ball_qpos] - env.cfg.task.p_g, tr["e"],
                               atol=1e-6)
    np.testing.assert_array_equal(tr["qpos"][0], np.asarray(state0.data.qpos))
    assert np.ptp(tr["qpos"][:, env.idx.drone_qpos + 2]) > 0  # the drone moves
    clip = render.panel(env, pid_pick.label, tr, 2, "side", 64, 96, 0.02)
    assert clip.shape[0] == 16
    mp4 = render.write_mp4(tmp_path / "pid.mp4", clip, fps=30)
    gif = render.write_gif(mp4.with_suffix(".gif"), clip[::3], fps=10)
    reader = imageio_ffmpeg.read_frames(str(mp4))
    meta = next(reader)
    assert meta["size"] == (96, clip.shape[1] + clip.shape[1] % 2) and len(list(reader)) == 16
    with Image.open(gif) as g:
        assert g.n_frames == 6 and g.size == (72, int(clip.shape[1] * 0.75))
    assert not list(tmp_path.glob(".*tmp*"))


class FakeViewer:
    """mujoco.viewer.launch_passive's handle, without a window."""

    def __init__(self, model, data):
        self.model, self.data, self.syncs = model, data, []

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        return False

    def is_running(self):
        return True

    def lock(self):
        return contextlib.nullcontext()

    def sync(self):
        self.syncs.append(self.data.qpos.copy())


def test_viewer_loop_steps_without_display(env, step, pid_pick):
    # conftest's env is the full-observation one that render uses; its jitted step is shared.
    assert env.cfg == video.video_env(EnvConfig()).cfg
    loop = render.ControllerLoop(env, pid_pick, 0.2, seconds=4 / 60, env_step=step)
    viewers = []

    def launch(m, d):
        viewers.append(FakeViewer(m, d))
        return viewers[-1]

    steps = render.view(loop, launch=launch, max_steps=7, realtime=False)
    assert steps == 7 and len(viewers[0].syncs) == 7
    assert viewers[0].data is loop.data
    np.testing.assert_array_equal(loop.data.qpos, np.asarray(loop.state.data.qpos))
    drone_z = [q[env.idx.drone_qpos + 2] for q in viewers[0].syncs]
    assert len(set(drone_z[:4])) == 4  # stepping moves the drone
    assert loop.episodes == 1 and int(loop.state.t) == 2  # restarted after 4 steps


def test_viewer_without_display_is_one_line(env, monkeypatch):
    loop = types.SimpleNamespace(env=env, data=mujoco.MjData(env.mj_model))  # never stepped

    def no_display(m, d):
        raise RuntimeError("could not initialize GLFW\nmore")

    with pytest.raises(ConfigError) as err:
        render.view(loop, launch=no_display)
    assert "\n" not in str(err.value) and "display" in str(err.value)
    # MuJoCo's own viewer would end the process without a display: refused before it starts.
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    monkeypatch.setattr(render.sys, "platform", "linux")
    with pytest.raises(ConfigError, match="DISPLAY is not set"):
        render.view(loop)


@pytest.mark.parametrize("egl_found", [False, True])
def test_missing_gl_is_one_line(model, monkeypatch, egl_found):
    def no_gl(*a, **k):
        raise ImportError("Cannot initialize a EGL device display. This likely means...\n"
                          "second line")

    monkeypatch.setenv("MUJOCO_GL", "egl")
    render.prepare_gl()
    monkeypatch.setattr(mujoco, "Renderer", no_gl)
    monkeypatch.setattr(ctypes.util, "find_library", lambda name: "libEGL.so.1" if egl_found else None)
    with pytest.raises(ConfigError) as err:
        render.frames(model[0], model[0].qpos0[None], "side", H, W)
    msg = str(err.value)
    assert "\n" not in msg and "libegl1" in msg and "libgl1-mesa-dri" in msg
    assert ("libEGL.so.1 is missing" in msg) != egl_found


def test_gl_backend_defaults_to_egl(monkeypatch):
    monkeypatch.delenv("MUJOCO_GL", raising=False)
    assert render.prepare_gl() == "egl"
    render.check_gl()  # a real context on this machine


def _cli_args(*argv):
    parser = argparse.ArgumentParser()
    sub = parser.add_subparsers(dest="command")
    video.add_parser(sub, cli._common)
    args = parser.parse_args(argv)
    return args, cli._settings(args)


@pytest.mark.parametrize("argv, words", [
    (("render", "--controller", "rl,ppo"), "unknown"),
    (("render", "--start", "1.5"), "off the beam"),
    (("render", "--seconds", "0"), "--seconds"),
    (("render", "--size", "big"), "WIDTHxHEIGHT"),
    (("render", "--out", "x.avi"), ".mp4"),
    (("render", "--camera", "top"), "no camera 'top'"),
    (("view", "--controller", "rl,pid"), "one controller"),
])
def test_bad_command_line_is_one_line(argv, words, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    args, settings = _cli_args(*argv)
    with pytest.raises(ConfigError) as err:
        args.func(args, settings)
    assert words in str(err.value) and "\n" not in str(err.value)
