"""The controller interface shared by PID, LQR and RL policies.

A controller is a pair of pure functions over pytrees, so every controller goes through
the same rollout and metric code (ballbeam_mjx/evaluate.py):

    init(params, full_obs) -> controller_state
    act(params, controller_state, full_obs) -> (action, controller_state)

and, for controllers that keep errors of their own (PID's e_{k-1}, e_{k-2}), a goal-change
hook for a bumpless goal switch:

    retarget(params, controller_state, shift) -> controller_state

where ``shift`` (old goal - new goal) is added to every stored error; the default keeps
the state (a controller that stores no error).

``full_obs`` is the whole observation vector (ballbeam_mjx/observation.py: e, e', e'', v_b,
theta, omega, v_rz, a_prev); a controller that sees less (PID, an RL actor with
PID-equivalent inputs) selects from it by field.
The action is the velocity increment a in m/s; the environment clips it to +-a_max.
"""

from __future__ import annotations

from typing import Any, Callable, NamedTuple


def keep_state(params, cstate, shift):
    """The default goal-change hook: nothing stored depends on the goal."""
    return cstate


class Controller(NamedTuple):
    name: str
    init: Callable[[Any, Any], Any]
    act: Callable[[Any, Any, Any], tuple[Any, Any]]
    retarget: Callable[[Any, Any, Any], Any] = keep_state
