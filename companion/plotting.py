"""PNG figures (matplotlib, Agg backend: no display needed)."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from companion.planning.speed_profile import SpeedProfile  # noqa: E402
from companion.planning.trajectory import TrajectoryPlan, TurnKind  # noqa: E402


MAX_LABELS = 40   # waypoint labels on a plan's top view at most


def equal_axes_3d(ax, points_enu: np.ndarray) -> None:
    """One metre the same length on the three axes of a 3-D plot of ``points_enu`` (east, north, up; N x 3): east
    and north both as long as the longer of them (a square top view), the height at least a fifth of that (a flat
    route still shows its height changes) and at least 1 m."""
    lo, hi = np.nanmin(points_enu, axis=0), np.nanmax(points_enu, axis=0)
    horizontal = max(float(np.max(hi[:2] - lo[:2])), 1.0)
    span = np.array([horizontal, horizontal, max(float(hi[2] - lo[2]), 0.2 * horizontal, 1.0)])
    mid = (lo + hi) / 2.0
    ax.set_xlim(mid[0] - span[0] / 2, mid[0] + span[0] / 2)
    ax.set_ylim(mid[1] - span[1] / 2, mid[1] + span[1] / 2)
    ax.set_zlim(mid[2] - span[2] / 2, mid[2] + span[2] / 2)
    ax.set_box_aspect(tuple(span))


def plot_plan(plan: TrajectoryPlan, profile: SpeedProfile, title: str, path: str | Path) -> None:
    """Top view of the planned path coloured by planned speed, and planned speed against distance."""
    fig, (top, speed) = plt.subplots(1, 2, figsize=(13, 5.5), gridspec_kw={"width_ratios": [1, 1.3]})
    pos = profile.position_ned_m
    points = top.scatter(pos[:, 1], pos[:, 0], c=profile.speed_m_s, s=4, cmap="viridis")
    fig.colorbar(points, ax=top, label="planned speed [m/s]")
    n = len(plan.waypoints)
    every = max(1, -(-n // MAX_LABELS))   # a dense route gets every k-th label, not n overlapping ones
    for i, wp in enumerate(plan.waypoints):
        marker = {TurnKind.STALL: "s", TurnKind.END: "D"}.get(wp.kind, "o")
        top.plot(wp.position_ned_m[1], wp.position_ned_m[0], marker, color="tab:red", mfc="none",
                 ms=6 if every == 1 else 3)
        if i % every == 0 or i == n - 1:
            top.annotate(f"{i}", (wp.position_ned_m[1], wp.position_ned_m[0]), textcoords="offset points",
                         xytext=(4, 4), fontsize=8)
    top.set_xlabel("east [m]")
    top.set_ylabel("north [m]")
    top.set_aspect("equal", adjustable="datalim")
    top.grid(True, alpha=0.3)
    top.set_title("planned path (top view)")

    speed.plot(profile.distance_m, profile.speed_m_s, lw=1.2, label="v_plan")
    turns = np.array([p == "turn" for p in profile.phase])
    if turns.any():
        speed.plot(profile.distance_m[turns], profile.speed_m_s[turns], ".", ms=2, color="tab:orange", label="turn (V_turn)")
    speed.axhline(plan.config.v_at_max_m_s, color="grey", ls="--", lw=0.8, label="v_at_max")
    speed.set_xlabel("distance along the path [m]")
    speed.set_ylabel("speed [m/s]")
    speed.set_ylim(bottom=0.0)
    speed.grid(True, alpha=0.3)
    speed.legend(loc="lower right", fontsize=8)
    speed.set_title(f"planned speed, {profile.duration_s:.1f} s at plan")
    fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
