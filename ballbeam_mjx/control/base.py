"""The controller interface shared by PID, LQR and RL policies.

A controller is a pair of pure functions over pytrees, so every controller goes through
the same rollout and metric code (ballbeam_mjx/evaluate.py):

    init(params, full_obs) -> controller_state
    act(params, controller_state, full_obs) -> (action, controller_state)

``full_obs`` is the full 8-vector [e, e', e'', v_b, theta, omega, v_rz, a_prev]; a
controller that sees less (PID, an RL actor with PID-equivalent inputs) selects from it.
The action is the velocity increment a in m/s; the environment clips it to +-a_max.
"""

from __future__ import annotations

from typing import Any, Callable, NamedTuple


class Controller(NamedTuple):
    name: str
    init: Callable[[Any, Any], Any]
    act: Callable[[Any, Any, Any], tuple[Any, Any]]
