"""The paper's figures from trajectories and result files (matplotlib, Agg backend)."""

from __future__ import annotations

import io
from pathlib import Path
from typing import Sequence

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from ..results import atomic_write_bytes, grid, interval  # noqa: E402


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


def obs_bars(rows: Sequence[dict], path: Path, title: str) -> None:
    """SR, SE and CONT per actor observation subset: mean bar, one dot per seed."""
    keys = (("SR", "SR (%)"), ("SE_mm", "SE (mm)"), ("CONT_s", "CONT (s)"))
    fig, axes = plt.subplots(1, 3, figsize=(13, 3.8))
    x = np.arange(len(rows))
    for ax, (k, label) in zip(axes, keys):
        ax.bar(x, [r[k]["mean"] for r in rows], color="C0", alpha=0.6)
        for i, r in enumerate(rows):
            ax.plot([i] * len(r[k]["per_seed"]), r[k]["per_seed"], "k.", ms=4)
        ax.set_xticks(x, [r["obs"] for r in rows], rotation=30, ha="right", fontsize=8)
        ax.set_ylabel(label)
    fig.suptitle(title, fontsize=11)
    _save(fig, path)


def convergence(curves: dict, path: Path, title: str) -> None:
    """Best objective so far vs candidates evaluated, per cap: stage 1 (random, its own
    episodes) left, stage 2 and the refinement (the same 1000 episodes) right."""
    fig, (a0, a1) = plt.subplots(1, 2, figsize=(10, 3.6))
    for cap, c in curves.items():
        a0.plot(np.arange(1, len(c["stage1"]) + 1), c["stage1"], label=f"v_max {cap}")
        a1.plot(np.arange(1, len(c["stage2_and_refinement"]) + 1), c["stage2_and_refinement"],
                label=f"v_max {cap}")
    a0.set_xscale("log")
    a0.set_xlabel("stage 1 candidates evaluated")
    a1.set_xlabel("finalists, then refinement candidates")
    for ax in (a0, a1):
        ax.set_ylabel("best score (SR - FR - 0.1 CONT)")
        ax.legend(fontsize=7)
    fig.suptitle(title, fontsize=11)
    _save(fig, path)


def cmaes_convergence(found: dict, search: dict, path: Path, title: str) -> None:
    """Per cap, best objective so far vs candidate-episodes: one line per CMA-ES start
    (``found``: cmaes_tune.tune's value) and the gain search's (``search``:
    tune_pid.search_curves; its first rung dashed, scored on other episodes)."""
    caps = list(found)
    fig, axes = plt.subplots(1, len(caps), figsize=(4.2 * len(caps), 3.6), squeeze=False)
    for ax, cap in zip(axes[0], caps):
        for start, r in found[cap].items():
            x, y = np.asarray(r["convergence"], float).T
            ax.plot(x, y, marker=".", label=f"CMA-ES from {start}")
        for part, pts in (search.get(cap) or {}).items():
            x, y = np.asarray(pts, float).T
            ax.plot(x, y, "k--" if part == "first rung" else "k-", lw=1,
                    label=f"gain search, {part}")
        ax.set_xscale("log")
        ax.set_title(f"v_max {cap}", fontsize=10)
        ax.set_xlabel("candidate-episodes")
        ax.set_ylabel("best objective (SR - FR - 0.1 CONT)")
        ax.legend(fontsize=6)
    fig.suptitle(title, fontsize=11)
    _save(fig, path)


def ladders(ladders: dict, path: Path) -> None:
    """The gap decomposition (experiments/decomposition.py), one column per cap: SR (top)
    and CONT (bottom) of each step with its 95% interval; a missing step is marked, never
    drawn; a failed training is drawn hollow."""
    caps = list(ladders)
    fig, axes = plt.subplots(2, len(caps), figsize=(4.6 * len(caps), 6.4), squeeze=False,
                             sharex=True)
    for j, cap in enumerate(caps):
        steps = ladders[cap]
        for i, key in enumerate(("SR", "CONT_s")):
            ax = axes[i, j]
            for x, s in enumerate(steps, 1):
                if s.row is None:
                    ax.text(x, 0.5, "missing", rotation=90, ha="center", va="center",
                            transform=ax.get_xaxis_transform(), color="0.5", fontsize=8)
                    continue
                lo, hi = interval(s.row, key)
                m = s.row[key]["mean"]
                ax.errorbar([x], [m], yerr=[[m - lo], [hi - m]], fmt="o", capsize=3, color="C0",
                            mfc="none" if s.status == "training failed" else "C0")
            ax.set_xlim(0.5, len(steps) + 0.5)
            ax.set_ylabel("SR %" if key == "SR" else "CONT s")
        axes[0, j].set_title(f"v_max {cap:g}", fontsize=10)
        axes[1, j].set_xticks(range(1, len(steps) + 1),
                              [f"{i} {s.key}" for i, s in enumerate(steps, 1)], fontsize=8,
                              rotation=30)
        axes[0, j].set_ylim(-3, 103)
    fig.suptitle("The gap decomposition (REPORT.md names the steps): hand-tuned PID -> RL on "
                 "the full observation", fontsize=11)
    _save(fig, path)


def heatmap(controllers: Sequence[str], conditions: Sequence[str], sr, path: Path,
            title: str) -> None:
    """SR (%) by controller (rows) and condition (columns), the value written in each cell."""
    sr = np.asarray(sr, float)
    fig, ax = plt.subplots(figsize=(1.0 + 0.75 * len(conditions), 1.2 + 0.55 * len(controllers)))
    im = ax.imshow(sr, cmap="RdYlGn", vmin=0, vmax=100, aspect="auto")
    ax.set_xticks(np.arange(len(conditions)), conditions, rotation=45, ha="right", fontsize=8)
    ax.set_yticks(np.arange(len(controllers)), controllers, fontsize=8)
    for i in range(sr.shape[0]):
        for j in range(sr.shape[1]):
            ax.text(j, i, f"{sr[i, j]:.0f}", ha="center", va="center", fontsize=7)
    fig.colorbar(im, ax=ax, label="SR (%)")
    ax.set_title(title, fontsize=10)
    _save(fig, path)


def noise_sr(controllers: Sequence[str], conditions: Sequence[tuple[str, float, int]], sr,
             path: Path, title: str) -> None:
    """SR (%) against the noise scale, one line per controller; conditions with latency
    are open markers at their noise scale (not on the line)."""
    sr = np.asarray(sr, float)
    plain = [j for j, (_, _, d) in enumerate(conditions) if d == 0]
    lagged = [j for j, (_, _, d) in enumerate(conditions) if d != 0]
    levels = sorted({conditions[j][1] for j in plain + lagged})
    pos = {x: i for i, x in enumerate(levels)}  # evenly spaced: 0, 0.3, 1, 3 are not linear
    fig, ax = plt.subplots(figsize=(7.5, 4.2))
    markers = "osD^vP*Xh<>"
    colors = plt.get_cmap("tab20")
    for i, label in enumerate(controllers):
        # decreasing sizes, varied markers, 20 colours, dashed RL trained for noise: lines
        # on top of each other stay visible and tellable apart
        color, mk, ms = colors(i % 20), markers[i % len(markers)], max(9 - 0.5 * i, 3)
        ls = "--" if "noise-trained" in label else "-"
        ax.plot([pos[conditions[j][1]] for j in plain], sr[i, plain], mk, ls=ls, color=color,
                label=label, lw=1.2, ms=ms, mfc=color)
        for j in lagged:
            ax.plot(pos[conditions[j][1]] + 0.12, sr[i, j], mk, mfc="none", color=color, ms=ms)
    ax.set_xticks(range(len(levels)), [f"x{x:g}" for x in levels])
    ax.set_xlabel("sensor noise (x NOISE_STD); open markers: the same with 1 step of latency")
    ax.set_ylabel("SR (%)")
    ax.set_ylim(-3, 103)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7, loc="center left", bbox_to_anchor=(1.01, 0.5))
    ax.set_title(title, fontsize=10)
    _save(fig, path)


def noise_sr_of_table(doc: dict, path: Path) -> None:
    """Table V's figure from table5.json's rows (what ``make sensing`` and ``make report``
    draw): SR against the noise scale per controller."""
    keys, names, cell = grid(doc["rows"])
    first = {r["condition"]: r for r in reversed(doc["rows"])}  # the first row of each
    conds = [(c, first[c]["noise"], first[c]["delay"]) for c in names]
    sr = [[cell[(k, c)]["SR"]["mean"] if (k, c) in cell else np.nan for c in names]
          for k in keys]
    ev = doc["eval"]
    noise_sr([k.label for k in keys], conds, sr, path,
             f"SR under sensor noise: {ev['episodes']} episodes x {ev['duration_s']:g} s")
