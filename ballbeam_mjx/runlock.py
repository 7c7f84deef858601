"""One process per run directory: an OS-level lock on ``<dir>/.lock``.

Two trainings on one run directory would interleave their checkpoints (orbax only warns),
and two table jobs merging rows into one file would lose one job's rows. The lock is
``fcntl.flock`` on a file in the directory, held while the job runs: the kernel releases
it when its holder exits or dies, SIGKILL included, so a killed run never leaves a lock
that blocks the next one (a PID file alone would leave a stale claim to guess about). The
file itself stays (removing it could let two processes lock two different files); it
holds the holder's PID and command, read only to name the other process in the refusal.

A job holds its run directory once, for all it does there; the functions it calls that
write there check the hold (:func:`require`). ``hold`` nests: a job that holds its run
directory can write a table there (which holds the table's folder) without locking itself
out.
"""

from __future__ import annotations

import contextlib
import fcntl
import os
import sys
import time
from pathlib import Path
from typing import Iterator, Optional

from .config import ConfigError

LOCK_NAME = ".lock"
_held: dict = {}  # resolved directory -> [file descriptor, depth] of this process


def command_line() -> str:
    """The command as the user gave it: BALLBEAM_COMMAND (the make target and its ARGS),
    else the CLI's arguments (a lock file names its holder by it, a result's provenance
    records it)."""
    return os.environ.get("BALLBEAM_COMMAND") or " ".join(["python -m ballbeam_mjx"] + sys.argv[1:])


def _holder(fd: int) -> str:
    """The other process as its lock file names it (it writes just after it locks)."""
    for _ in range(10):
        text = os.pread(fd, 4096, 0).decode(errors="replace").strip()
        if text:
            pid, _, command = text.partition(" ")
            return f"process {pid} ({command})" if command else f"process {pid}"
        time.sleep(0.05)
    return "another process"


def _acquire(d: Path, wait_s: float, hint: str) -> int:
    try:
        d.mkdir(parents=True, exist_ok=True)
        fd = os.open(d / LOCK_NAME, os.O_RDWR | os.O_CREAT, 0o644)
    except OSError as err:
        raise ConfigError(f"cannot write {d}: {err.strerror or err}") from err
    deadline = time.monotonic() + wait_s
    while True:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            break
        except BlockingIOError:
            if time.monotonic() >= deadline:
                holder = _holder(fd)
                os.close(fd)
                raise ConfigError(f"{d} is in use by {holder}; {hint}") from None
            time.sleep(0.1)
    try:
        os.ftruncate(fd, 0)
        os.pwrite(fd, f"{os.getpid()} {command_line()}\n".encode(), 0)
    except OSError as err:
        os.close(fd)
        raise ConfigError(f"cannot write {d / LOCK_NAME}: {err.strerror or err}") from err
    return fd


@contextlib.contextmanager
def hold(directory: Optional[Path], wait_s: float = 0.0,
         hint: str = "wait for it or use another --run-dir") -> Iterator[None]:
    """Hold ``directory`` (created if absent) for the block: refused at once, or after
    ``wait_s`` seconds of trying, with a ConfigError naming the holder. None: no lock."""
    if directory is None:
        yield
        return
    d = Path(directory).resolve()
    if d not in _held:
        _held[d] = [_acquire(d, wait_s, hint), 0]
    _held[d][1] += 1
    try:
        yield
    finally:
        _held[d][1] -= 1
        if _held[d][1] == 0:
            os.close(_held.pop(d)[0])  # closing the last descriptor releases the lock


def require(directory: Optional[Path]) -> None:
    """Refuse to touch ``directory`` unless this process holds it (None: nothing to hold).
    One job holds its run directory once, around all it does there (experiments/train.run,
    the ablation's and the bench's groups); what works inside (training.train, clear_run)
    checks the hold instead of taking it again."""
    if directory is not None and Path(directory).resolve() not in _held:
        raise RuntimeError(f"{directory} is not held: wrap the work in runlock.hold(run_dir)")
