"""Traced programs kept on disk (``jax.export``), so that a second process skips tracing.

Why: JAX's persistent compilation cache (``JAX_COMPILATION_CACHE_DIR``, which the Makefile
sets) keeps XLA's executables, but every process still traces and lowers a program in
Python before it can look one up. For the training program that is 7-10 s on one core
(the MJX step, vmapped over envs and runs inside two scans), most of a warm first call.
A program kept here is the traced and lowered StableHLO itself: loading it takes well
under a second, and its compile is then a hit in JAX's cache.

Every call goes through the exported program, the first one included, so a run reads the
same program whether or not it was on disk (on one machine the results are bitwise those
of the plain ``jax.jit``: ``tests/test_program_cache.py``). A program's file is named by a
hash of everything that shapes it: the caller's key (the configs it was built from), the
arguments' shapes, dtypes and tree, this package's source, the model file, the versions
of the libraries that trace it and the backend. Any change to one of them is another
file, never a stale program. Off when ``BALLBEAM_PROGRAM_CACHE_DIR`` is unset or empty,
and on more than one device (the programs' shardings are not part of the key).
"""

from __future__ import annotations

import functools
import hashlib
import importlib.metadata
import json
import os
import pickle
import warnings
from pathlib import Path
from typing import Any, Callable, Optional

import jax
import jax.scipy.linalg  # noqa: F401 (_prepare_linalg)

from .config import ConfigError
from .paths import REPO_ROOT
from .results import atomic_write_bytes

ENV_VAR = "BALLBEAM_PROGRAM_CACHE_DIR"
_LIBRARIES = ("jax", "jaxlib", "mujoco", "mujoco-mjx", "brax", "flax", "optax")


def cache_dir() -> Optional[Path]:
    """Where programs are kept, or None (off)."""
    where = os.environ.get(ENV_VAR, "")
    return Path(where) if where and jax.device_count() == 1 else None


@functools.lru_cache(maxsize=1)
def code_fingerprint() -> str:
    """A hash of the package's source and of the libraries' versions: what traces a program."""
    h = hashlib.sha256()
    for path in sorted((REPO_ROOT / "ballbeam_mjx").rglob("*.py")):
        h.update(path.relative_to(REPO_ROOT).as_posix().encode())
        h.update(path.read_bytes())
    for name in _LIBRARIES:
        try:
            h.update(f"{name}={importlib.metadata.version(name)}".encode())
        except importlib.metadata.PackageNotFoundError:
            h.update(f"{name}=none".encode())
    return h.hexdigest()


def program_key(name: str, key: Any, args: tuple, files: tuple = ()) -> str:
    """The file name of a program: its name, the caller's key, each argument leaf's path,
    shape and dtype, the files it reads while tracing (``files``: e.g. the MJCF), the code
    and the backend. (Paths, not the tree's repr: static node data such as MJX's numpy
    fields print with their addresses, which differ between processes and calls.)"""
    h = hashlib.sha256()
    leaves = [(jax.tree_util.keystr(path), tuple(a.shape), str(a.dtype), bool(a.weak_type))
              for path, a in ((p, jax.typeof(x)) for p, x in
                              jax.tree_util.tree_flatten_with_path(args)[0])]
    for part in (name, json.dumps(key, sort_keys=True, default=str), repr(leaves),
                 code_fingerprint(), jax.default_backend(),
                 jax.devices()[0].device_kind, str(jax.config.jax_enable_x64),
                 str(jax.config.jax_default_matmul_precision)):
        h.update(part.encode())
        h.update(b"\0")
    for f in files:
        h.update(Path(f).read_bytes())
    return f"{name}-{h.hexdigest()[:32]}.jaxexport"


@functools.lru_cache(maxsize=1)
def _prepare_linalg() -> None:
    """Lower one small Cholesky factor and solve, once per process. jaxlib binds its linear
    algebra kernels (LAPACK on the CPU) when it first lowers one; a program read back from
    disk is never lowered from Python, and running it before that binding segfaults."""
    a = jax.numpy.eye(2, dtype=jax.numpy.float32)
    jax.jit(lambda m: jax.scipy.linalg.cho_solve(jax.scipy.linalg.cho_factor(m), m)).lower(a)


def _load_or_export(path: Path, flat: Callable, leaves: list, out_tree: list):
    """(exported program, output tree): read back from ``path``, or traced and written there.
    The file is a pickle of the serialized program and its output tree (the tree's node
    types are the package's and its libraries', which jax.export does not serialize)."""
    if path.is_file():
        try:
            doc = pickle.loads(path.read_bytes())
            return jax.export.deserialize(bytearray(doc["program"])), doc["out_tree"]
        except Exception:  # a truncated or foreign file: export again, replacing it
            pass
    blob = bytes(jax.export.export(jax.jit(flat))(*leaves).serialize())
    try:
        atomic_write_bytes(path, pickle.dumps({"program": blob, "out_tree": out_tree[0]}))
    except ConfigError as err:  # the cache only saves time: go on without it
        warnings.warn(f"program cache: {err}", stacklevel=3)
    return jax.export.deserialize(bytearray(blob)), out_tree[0]


def cached(fn: Callable, name: str, key: Any, files: tuple = ()) -> Callable:
    """``fn`` (a pure function of pytrees of arrays) run from a program kept on disk when
    the cache is on, else ``fn`` itself. One program per argument shape; the first call
    with a shape traces and writes it (or reads it back from an earlier process)."""
    programs: dict = {}  # (tree, avals) -> (program, output tree): hashing once per shape

    def call(*args):
        where = cache_dir()
        if where is None:
            return fn(*args)
        leaves, treedef = jax.tree_util.tree_flatten(args)
        # Every leaf committed to the one device: the program's outputs come back so, and a
        # first call on uncommitted inputs would otherwise compile it a second time.
        if not all(isinstance(x, jax.Array) and x.committed for x in leaves):
            leaves = jax.device_put(leaves, jax.devices()[0])
        signature = (treedef, tuple(map(jax.typeof, leaves)))
        if signature not in programs:
            path = where / program_key(name, key, args, files)
            out_tree = []

            def flat(*xs):
                out = fn(*jax.tree_util.tree_unflatten(treedef, xs))
                out_leaves, tree = jax.tree_util.tree_flatten(out)
                out_tree.append(tree)
                return out_leaves

            _prepare_linalg()
            exported, tree = _load_or_export(path, flat, leaves, out_tree)
            programs[signature] = (jax.jit(exported.call), tree)
        run, tree = programs[signature]
        return jax.tree_util.tree_unflatten(tree, run(*leaves))

    return call
