"""ballbeam-mjx: drone ball-balancing in MuJoCo-MJX + JAX (PID vs RL, the H1-H3 ablation)."""

import contextlib as _contextlib
import io as _io

# mujoco.mjx prints "Failed to import warp" on every import when its optional Warp backend
# is absent (we use the JAX backend): keep that noise out of every command's output.
with _contextlib.redirect_stdout(_io.StringIO()):
    from mujoco import mjx as _mjx  # noqa: F401

__version__ = "0.1.0"
