"""Fault injection for the reliability tests: kill this process at a chosen moment.

``BALLBEAM_FAULT_AT=<point>:<n>`` makes the ``n``-th call of ``point(<point>)`` in this
process SIGKILL the process itself (a real kill: no handler, no cleanup, as the OOM
killer or a lost machine would). ``BALLBEAM_FAULT_AT=<point>:<n>:enospc`` raises
``OSError(ENOSPC)`` there instead, as a full disk would. The points:

* ``train_call``       a jitted training call has returned, before its monitor, its
                       TensorBoard events and its checkpoint (training.train);
* ``checkpoint_save``  a checkpoint's files are written, before orbax renames its
                       temporary folder to the step (checkpoint.save);
* ``final_eval``       the final evaluation has run, before anything of it is written
                       (experiments/train.evaluate_runs);
* ``write``            halfway through any atomic file write: result tables, policy files,
                       figures, TensorBoard events, REPORT.md (results.atomic_write_bytes).

The hook prints one line to stderr first (``fault: kill at write #3 (<path>)``), so a
test knows which file was being written. It exists for tests/test_faults.py; unset (the
normal case) ``point`` returns at its first comparison.
"""

from __future__ import annotations

import errno
import os
import signal
import sys
from typing import Optional

ENV = "BALLBEAM_FAULT_AT"
POINTS = ("train_call", "checkpoint_save", "final_eval", "write")
ACTIONS = ("kill", "enospc")


def _parse(spec: Optional[str]) -> Optional[tuple[str, int, str]]:
    if not spec:
        return None
    parts = spec.split(":")
    if len(parts) not in (2, 3) or parts[0] not in POINTS or not parts[1].isdigit() \
            or int(parts[1]) < 1 or (len(parts) == 3 and parts[2] not in ACTIONS):
        raise ValueError(f"bad {ENV}={spec!r}: <point>:<n>[:<action>], point one of {POINTS}, "
                         f"n >= 1, action one of {ACTIONS}")
    return parts[0], int(parts[1]), parts[2] if len(parts) == 3 else "kill"


_PLAN = _parse(os.environ.get(ENV))
_reached: dict = {}


def point(name: str, what: object = "") -> None:
    """A moment a fault can hit (see the module docstring); nothing when none is armed."""
    if _PLAN is None or _PLAN[0] != name:
        return
    _reached[name] = _reached.get(name, 0) + 1
    if _reached[name] != _PLAN[1]:
        return
    action = _PLAN[2]
    print(f"fault: {action} at {name} #{_PLAN[1]}" + (f" ({what})" if what else ""),
          file=sys.stderr, flush=True)
    if action == "kill":
        os.kill(os.getpid(), signal.SIGKILL)
    raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC), str(what))


def checkpoint_temporary_path():
    """orbax's ``temporary_path_class``: None (orbax's own choice) unless a fault is armed at
    ``checkpoint_save``; then orbax's local-disk class (a temporary folder renamed when
    complete) with the point just before the rename, so a kill lands inside a save."""
    if _PLAN is None or _PLAN[0] != "checkpoint_save":
        return None
    from orbax.checkpoint.path import atomicity  # lazy: only a test's armed fault needs orbax here

    class FaultBeforeRename(atomicity.AtomicRenameTemporaryPath):
        async def finalize(self, *args, **kwargs):
            if self.get_final().name.isdigit():  # the step's folder, not one of its items
                point("checkpoint_save", self.get_final())
            return await super().finalize(*args, **kwargs)

    return FaultBeforeRename
