"""Draws docs/hierarchy.png, the control hierarchy shown in the README.

Run from the repository root: `.venv/bin/python docs/hierarchy.py`. Pure matplotlib, no
package import, so the picture can be redrawn without JAX or MuJoCo.
"""

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
from matplotlib.patches import FancyArrowPatch, FancyBboxPatch  # noqa: E402

OUT = Path(__file__).with_name("hierarchy.png")
W, H = 11.2, 6.7  # inches; at 100 dpi 1120 x 670 px
BOX_X, BOX_W, BOX_H = 0.95, 6.5, 0.92  # data units = inches
# (title, detail, face colour, edge colour): top to bottom, the order the signal flows.
BOXES = [
    ("60 Hz policy (RL)  or  incremental PID",
     r"one action $a$ per high-level step: an increment of the velocity command",
     "#dbe8f6", "#2f6fad"),
    (r"vertical velocity command $v_{rz}$",
     r"$v_{rz,k}$ = clip($v_{rz,k-1}$ + clip($a_k$, $\pm a_{max}$), $\pm v_{max}$)",
     "#eeeeee", "#666666"),
    ("180 Hz SE(3) geometric controller",
     r"tracks (0, 0, $v_{rz}$); holds x, y over the beam tip and yaw at 0",
     "#fbe3cf", "#c0661b"),
    ("4 rotor thrusts",
     r"first-order lag on rotor speed ($\tau_{up}$ 12.5 ms, $\tau_{down}$ 25 ms)",
     "#f6d9d9", "#b03a3a"),
    ("MJX physics  (1/180 s step)",
     "drone, rope (one-sided tendon), hinged beam, rolling ball",
     "#dcefdc", "#3a8a3a"),
]
TOP, GAP = 6.42, 0.38  # y of the first box's top edge; vertical gap between boxes


def box_y(i: int) -> float:
    """Bottom edge of box i."""
    return TOP - BOX_H - i * (BOX_H + GAP)


def draw_box(ax, i: int, title: str, detail: str, face: str, edge: str) -> None:
    y = box_y(i)
    ax.add_patch(FancyBboxPatch((BOX_X, y), BOX_W, BOX_H, boxstyle="round,pad=0,rounding_size=0.12",
                                facecolor=face, edgecolor=edge, linewidth=1.8))
    cx = BOX_X + BOX_W / 2
    ax.text(cx, y + BOX_H * 0.66, title, ha="center", va="center", fontsize=15,
            fontweight="bold", color="#1a1a1a")
    ax.text(cx, y + BOX_H * 0.28, detail, ha="center", va="center", fontsize=11.5, color="#333333")


def arrow(ax, start, end, color="#333333", style="-|>", lw=1.8, ls="-", rad=0.0) -> None:
    ax.add_patch(FancyArrowPatch(start, end, arrowstyle=style, mutation_scale=18, color=color,
                                 linewidth=lw, linestyle=ls,
                                 connectionstyle=f"arc3,rad={rad}", shrinkA=0, shrinkB=0))


def draw_feedback(ax) -> None:
    """High-level loop on the right (observations to the policy, 60 Hz) and the low-level
    loop on the left (the drone's own state to the SE(3) controller, 180 Hz)."""
    right, xr = BOX_X + BOX_W, BOX_X + BOX_W + 0.6
    y_phys, y_pol = box_y(4) + BOX_H / 2, box_y(0) + BOX_H / 2
    ax.plot([right, xr, xr], [y_phys, y_phys, y_pol], color="#2f6fad", lw=2.2)
    arrow(ax, (xr, y_pol), (right, y_pol), color="#2f6fad", lw=2.2)
    ym = (y_phys + y_pol) / 2
    ax.text(xr + 0.2, ym + 1.2, "observations (60 Hz)", ha="left", va="center", fontsize=13,
            fontweight="bold", color="#2f6fad")
    obs = [r"$e = p_b - p_g$  (ball to goal)", r"$e'$, $e''$  (its differences)",
           r"$v_b$  (ball velocity)", r"$\theta$, $\omega$  (beam angle, rate)",
           r"$v_{rz}$  (velocity command)", r"$a_{prev}$  (last action)"]
    for k, line in enumerate(obs):
        ax.text(xr + 0.3, ym + 0.78 - 0.34 * k, line, ha="left", va="center", fontsize=12,
                color="#1a1a1a")
    ax.text(xr + 0.2, ym - 1.4, r"PID reads $e$, $e'$, $e''$ only", ha="left", va="center",
            fontsize=11, style="italic", color="#555555")
    left, xl = BOX_X, BOX_X - 0.42
    y_se3 = box_y(2) + BOX_H / 2
    ax.plot([left, xl, xl], [y_phys, y_phys, y_se3], color="#c0661b", lw=1.6, ls=(0, (4, 3)))
    arrow(ax, (xl, y_se3), (left, y_se3), color="#c0661b", lw=1.6)
    ax.text(xl - 0.14, (y_phys + y_se3) / 2, "drone state (180 Hz)", ha="center", va="center",
            rotation=90, fontsize=11, color="#c0661b")


def main() -> None:
    fig = plt.figure(figsize=(W, H), dpi=100)
    ax = fig.add_axes((0, 0, 1, 1))
    ax.set_xlim(0, W)
    ax.set_ylim(0, H)
    ax.axis("off")
    for i, spec in enumerate(BOXES):
        draw_box(ax, i, *spec)
    cx = BOX_X + BOX_W / 2
    for i in range(len(BOXES) - 1):
        arrow(ax, (cx, box_y(i)), (cx, box_y(i + 1) + BOX_H))
    draw_feedback(ax)
    fig.savefig(OUT, dpi=100, facecolor="white")
    print(f"wrote {OUT}")


if __name__ == "__main__":
    main()
