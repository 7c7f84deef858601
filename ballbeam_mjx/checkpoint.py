"""Training checkpoints: the whole training state through orbax's CheckpointManager.

Everything the next iteration depends on is saved (learner, optimiser, normaliser, keys,
the envs' physics and controller state, the running episode returns), so a resumed run
continues bitwise where the interrupted one stopped. Orbax writes each step into a
temporary folder and renames it when complete: a killed process never leaves half a
checkpoint (a save killed midway leaves its temporary folder, which listing the steps
skips, so a resume takes the step before, and which that step's next save replaces;
tests/test_faults.py kills one). The history of progress lines and the run's config
travel in the same step.
"""

from __future__ import annotations

import shutil
import time
import warnings
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from . import faults
from .config import ConfigError

KEEP = 2  # checkpoints kept: the newest, and one to fall back on if it is damaged


def _manager(run_dir: Path, create: bool = True):
    import orbax.checkpoint as ocp  # lazy: a third of a second to import, for checkpoints only
    options = ocp.CheckpointManagerOptions(max_to_keep=KEEP, create=create,
                                           enable_async_checkpointing=False,
                                           temporary_path_class=faults.checkpoint_temporary_path())
    return ocp.CheckpointManager(Path(run_dir).resolve() / "checkpoints", options=options)


def steps(run_dir: Path) -> list[int]:
    """The saved calls, oldest first. Read while another process saves, a step directory
    can vanish between orbax's listing and its stat (the save's atomic rename): read again."""
    if not (Path(run_dir) / "checkpoints").is_dir():
        return []
    for attempt in range(5):
        try:
            return sorted(_manager(run_dir, create=False).all_steps())
        except FileNotFoundError:
            if attempt == 4:
                raise
            time.sleep(0.05)


def _leaves(tree) -> dict:
    """The non-empty array leaves by position: orbax cannot store MJX's zero-size arrays,
    and their value is their shape, which the template restores."""
    leaves = jax.tree_util.tree_leaves(tree)
    return {f"leaf{i:05d}": x for i, x in enumerate(leaves) if np.prod(x.shape) > 0}


def _rebuild(template, stored: dict):
    """The template's tree from the stored leaves, as uncommitted arrays like a fresh
    state's (orbax hands back some committed ones: another jit cache key, a recompile)."""
    leaves, treedef = jax.tree_util.tree_flatten(template)
    out = [jnp.asarray(np.asarray(stored[f"leaf{i:05d}"])) if np.prod(x.shape) > 0
           else jnp.zeros(x.shape, x.dtype) for i, x in enumerate(leaves)]
    return jax.tree_util.tree_unflatten(treedef, out)


def save(run_dir: Path, call: int, ts, history: dict, meta: dict) -> None:
    """Save the training state after ``call`` jitted calls; older steps beyond KEEP go. A
    failed write (a full disk) is a one-line error; the steps saved before stay."""
    import orbax.checkpoint as ocp  # lazy: a third of a second to import, for checkpoints only
    try:
        mngr = _manager(run_dir)
        mngr.save(call, args=ocp.args.Composite(
            state=ocp.args.StandardSave(_leaves(jax.device_get(ts))),
            extra=ocp.args.JsonSave({"call": call, "history": history, **meta})))
        mngr.wait_until_finished()
        mngr.close()
    except OSError as err:
        raise ConfigError(f"cannot write checkpoint {call} in {Path(run_dir) / 'checkpoints'}: "
                          f"{err.strerror or err}") from err


def _restore_step(mngr, step: int, abstract_ts):
    import orbax.checkpoint as ocp  # lazy: a third of a second to import, for checkpoints only
    abstract = {k: jax.ShapeDtypeStruct(v.shape, v.dtype) for k, v in _leaves(abstract_ts).items()}
    got = mngr.restore(step, args=ocp.args.Composite(
        state=ocp.args.StandardRestore(abstract), extra=ocp.args.JsonRestore()))
    return _rebuild(abstract_ts, got["state"]), got["extra"]


def nothing_to_resume(run_dir: Path) -> ConfigError:
    return ConfigError(f"no checkpoint to resume in {run_dir} (a run stopped before its first "
                       "checkpoint starts again without --resume)")


def restore(run_dir: Path, abstract_ts, meta: dict):
    """(call, training state, history) of the newest readable checkpoint. A damaged newest
    one falls back to the one before it, with a warning; none readable is a clear error."""
    found = steps(run_dir)
    if not found:
        raise nothing_to_resume(run_dir)
    mngr = _manager(run_dir, create=False)
    errors = []
    for step in reversed(found):
        try:
            ts, extra = _restore_step(mngr, step, abstract_ts)
        except Exception as err:  # orbax raises many types for damaged files
            errors.append(f"step {step}: {str(err).splitlines()[0] if str(err) else type(err).__name__}")
            continue
        if extra.get("config") != meta["config"]:
            raise ConfigError(f"checkpoint {step} in {run_dir} was made with another config: "
                              "resume with the same options, or start over with --fresh")
        if errors:
            warnings.warn(f"damaged checkpoint(s) skipped ({'; '.join(errors)}); resuming from "
                          f"call {step}", stacklevel=2)
        return int(extra["call"]), ts, extra["history"]
    raise ConfigError(f"corrupt checkpoints in {run_dir}: {'; '.join(errors)}")


def clear(run_dir: Path) -> None:
    """Remove every checkpoint of the run (``--fresh``)."""
    shutil.rmtree(Path(run_dir) / "checkpoints", ignore_errors=True)
