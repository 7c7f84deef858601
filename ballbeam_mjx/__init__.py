"""ballbeam-mjx: drone ball-balancing in MuJoCo-MJX + JAX (PID vs RL, the H1-H3 ablation)."""

import contextlib as _contextlib
import io as _io

# mujoco.mjx prints "Failed to import warp" on every import when its optional Warp backend
# is absent (we use the JAX backend): keep that noise out of every command's output.
with _contextlib.redirect_stdout(_io.StringIO()):
    from mujoco import mjx as _mjx  # noqa: F401

__version__ = "0.1.0"

# gymnasium.make("BallBeam-v0") / make_vec(...) after `import ballbeam_mjx` (Gymnasium 1.x
# reads no plugin entry points). By name, so the env's module loads only when one is made;
# skipped where gymnasium is absent (the GPU machine's wheel set), so the rest still imports.
GYM_ENV_ID = "BallBeam-v0"
try:
    import gymnasium as _gymnasium
except ImportError:  # pragma: no cover - the GPU machine
    _gymnasium = None
if _gymnasium is not None and GYM_ENV_ID not in _gymnasium.registry:
    _gymnasium.register(id=GYM_ENV_ID, entry_point="ballbeam_mjx.gym_env:BallBeamGymEnv",
                        vector_entry_point="ballbeam_mjx.gym_env:BallBeamVectorEnv")
