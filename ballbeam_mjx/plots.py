"""The paper's figures from trajectories and result files (matplotlib, Agg backend)."""

from __future__ import annotations

import io
from pathlib import Path
from typing import Sequence

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from .results import atomic_write_bytes  # noqa: E402


def _save(fig, path: Path) -> None:
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=120, bbox_inches="tight")
    plt.close(fig)
    atomic_write_bytes(Path(path), buf.getvalue())


def timeseries(panels: Sequence[tuple[str, dict]], dt: float, path: Path, title: str) -> None:
    """Fig. 3/4 style: per controller, ball error (top) and velocity increment (bottom)."""
    n = len(panels)
    fig, axes = plt.subplots(2, n, figsize=(4.2 * n, 5.2), sharex=True, squeeze=False)
    for j, (label, tr) in enumerate(panels):
        t = np.arange(len(tr["e"])) * dt
        ax = axes[0, j]
        ax.plot(t, np.asarray(tr["e"]), color="C0")
        ax.axhspan(-0.02, 0.02, color="C2", alpha=0.15, lw=0)
        ax.axhline(0.0, color="k", lw=0.5)
        ax.set_title(label, fontsize=10)
        ax.set_ylabel("ball error e (m)") if j == 0 else None
        ax = axes[1, j]
        ax.plot(t, np.asarray(tr["a"]), color="C1", lw=0.8)
        ax.set_xlabel("time (s)")
        ax.set_ylabel("velocity increment a (m/s)") if j == 0 else None
    fig.suptitle(title, fontsize=11)
    _save(fig, path)


def learning_curve(steps, reward, sr, path: Path, title: str) -> None:
    """Mean episode reward and evaluation SR against env steps, one line per seed."""
    steps, reward, sr = np.asarray(steps), np.asarray(reward), np.asarray(sr)
    fig, (a0, a1) = plt.subplots(1, 2, figsize=(10, 3.6))
    for s in range(reward.shape[1]):
        a0.plot(steps, reward[:, s], lw=1)
        a1.plot(steps, sr[:, s], lw=1, label=f"run {s}")
    a0.set_xlabel("env steps")
    a0.set_ylabel("mean reward per step")
    a1.set_xlabel("env steps")
    a1.set_ylabel("eval SR (%)")
    a1.set_ylim(-2, 102)
    a1.legend(fontsize=7)
    fig.suptitle(title, fontsize=11)
    _save(fig, path)
