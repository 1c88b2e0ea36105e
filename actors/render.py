"""Pictures of episodes: obstacles, enemies with their visibility polygons, the agent's trajectory coloured
by exposure, candidates and the chosen subgoals. People look at these before they read numbers."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.collections import LineCollection  # noqa: E402

from actors.world import World  # noqa: E402
from common.candidates import Candidates  # noqa: E402


def draw(ax, world: World, subgoals: list[np.ndarray] | None = None, cands: Candidates | None = None, title: str = "") -> None:
    """Draw one episode's state and history onto a matplotlib axis: the enemies' visibility polygons as they
    are now, the agent's path coloured by exposure (red where an enemy saw it), candidates now."""
    x0, y0, x1, y1 = world.cfg.bounds
    ax.set_xlim(x0, x1)
    ax.set_ylim(y0, y1)
    ax.set_aspect("equal")
    ax.add_patch(plt.Rectangle((x0, y0), x1 - x0, y1 - y0, fill=False, lw=2, color="k"))
    for poly in world.map.obstacles:
        ax.add_patch(plt.Polygon(poly, color="0.35"))
    for i, poly in enumerate(world.visibility_polygons()):
        for part in getattr(poly, "geoms", [poly]):
            label = "enemy FoVs (now)" if i == 0 else None
            ax.add_patch(plt.Polygon(np.asarray(part.exterior.coords), color="tab:red", alpha=0.18, lw=0, label=label))
    e = world.enemy_pos
    ax.scatter(e[:, 0], e[:, 1], c="tab:red", s=30, zorder=5, label="enemies")
    ax.quiver(e[:, 0], e[:, 1], np.cos(world.enemy_heading), np.sin(world.enemy_heading), color="tab:red", scale=25, zorder=5)
    traj = np.asarray(world.trajectory)
    exposed = np.asarray(world.exposed_trace[1:], dtype=bool)
    seen_rgba, unseen_rgba = (0.85, 0.1, 0.1, 1.0), (0.1, 0.3, 0.9, 1.0)
    if len(traj) > 1:
        # Segment i ends at the position reached by step i + 1, when exposure was checked.
        segs = np.stack([traj[:-1], traj[1:]], axis=1)
        colors = np.where(exposed[:, None], [seen_rgba], [unseen_rgba])
        ax.add_collection(LineCollection(segs, colors=colors, lw=2, zorder=4))
    ax.plot([], [], color=unseen_rgba, lw=2, label="path, unseen")
    ax.plot([], [], color=seen_rgba, lw=2, label="path, seen")
    ax.scatter(*world.cfg.start, marker="o", c="tab:blue", s=60, zorder=6, label="start")
    ax.add_patch(plt.Circle(world.xy, world.cfg.agent_radius, fc="white", ec="tab:blue", lw=1.5, zorder=7, label="agent"))
    ax.add_patch(plt.Circle(world.goal, world.cfg.goal_radius, color="tab:green", alpha=0.5, zorder=3, label="goal"))
    if cands is not None:
        ok = cands.mask
        listed = (cands.obstacle >= 0) | (np.arange(cands.count) == 0)
        ax.scatter(*cands.points[ok].T, marker="+", c="tab:green", s=60, zorder=6, label="valid candidates")
        ax.scatter(*cands.points[~ok & listed].T, marker="x", c="0.6", s=40, zorder=6, label="masked candidates")
        # Visibility is tested at the approach points: join each to its centroid.
        obst = cands.obstacle >= 0
        ax.add_collection(
            LineCollection(np.stack([cands.points[obst], cands.approach[obst]], axis=1), colors="0.5", lw=0.6, zorder=5)
        )
        colors = np.where(ok[obst], "tab:green", "0.6")
        ax.scatter(*cands.approach[obst].T, marker=".", c=colors, s=25, zorder=6, label="approach points")
    if subgoals:
        sg = np.asarray(subgoals)
        ax.scatter(sg[:, 0], sg[:, 1], marker="*", c="gold", edgecolors="k", s=140, zorder=7, label="chosen subgoals")
    m = world.metrics()
    ax.set_title(
        title
        or f"map {world.map_seed} ep {world.episode_seed}, t = {world.t * world.cfg.dt:.1f} s: success {m['success']:.0f}, "
        f"collision {m['collision']:.0f}, exposure {m['exposure']:.1f} s",
        fontsize=9,
    )
    # Outside the workspace, so it never hides an enemy or an obstacle.
    ax.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=7, borderaxespad=0.0)


def render_png(world: World, path: str | Path, subgoals=None, cands=None, title: str = "") -> Path:
    """Write one episode's picture to a PNG file."""
    fig, ax = plt.subplots(figsize=(7.6, 6), dpi=110)
    draw(ax, world, subgoals, cands, title)
    fig.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path)
    plt.close(fig)
    return path


def render_rgb(world: World, subgoals=None, cands=None) -> np.ndarray:
    """The same picture as an (H, W, 3) uint8 array (gymnasium's rgb_array mode)."""
    fig, ax = plt.subplots(figsize=(5.4, 4), dpi=80)
    draw(ax, world, subgoals, cands)
    fig.canvas.draw()
    rgb = np.asarray(fig.canvas.buffer_rgba())[..., :3].copy()
    plt.close(fig)
    return rgb
