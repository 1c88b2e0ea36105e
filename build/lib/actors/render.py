"""Pictures of episodes: obstacles, enemies with their tracks and visibility polygons, the agent's trajectory
coloured by exposure, candidates and the chosen subgoals; and the same as an animated GIF, frame by frame, so
each red "seen" stretch shows the enemy that saw it. People look at these before they read numbers."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.animation import PillowWriter  # noqa: E402
from matplotlib.collections import LineCollection, PolyCollection  # noqa: E402

from actors.world import World  # noqa: E402
from common.candidates import Candidates  # noqa: E402
from common.geometry import EnemyState, seen_by, visibility_polygons  # noqa: E402

SEEN_RGBA, UNSEEN_RGBA = (0.85, 0.1, 0.1, 1.0), (0.1, 0.3, 0.9, 1.0)


@dataclasses.dataclass(frozen=True)
class Decision:
    """One high-level decision of a subgoal method, for the animation."""

    t: int
    """Low-level step at which it was made."""
    candidates: Candidates
    """The candidates it chose from."""
    chosen: int
    """Index of the chosen candidate."""


def _enemies_at(world: World, t: int) -> EnemyState:
    pos, heading = world.enemy_trace[t]
    return EnemyState(pos, heading, world.enemy_aperture, world.cfg.fov_range, world.cfg.ring_range)


def _draw_map(ax, world: World) -> None:
    x0, y0, x1, y1 = world.cfg.bounds
    ax.set_xlim(x0, x1)
    ax.set_ylim(y0, y1)
    ax.set_aspect("equal")
    ax.add_patch(plt.Rectangle((x0, y0), x1 - x0, y1 - y0, fill=False, lw=2, color="k"))
    for poly in world.map.obstacles:
        ax.add_patch(plt.Polygon(poly, color="0.35"))
    ax.scatter(*world.cfg.start, marker="o", c="tab:blue", s=60, zorder=6, label="start")
    ax.add_patch(plt.Circle(world.goal, world.cfg.goal_radius, color="tab:green", alpha=0.5, zorder=3, label="goal"))


def _draw_fovs(ax, polys: list, label: str) -> None:
    parts = [np.asarray(part.exterior.coords) for poly in polys for part in getattr(poly, "geoms", [poly])]
    # One collection, outside the data limits: add_patch would compute limits from every vertex, every frame.
    ax.add_collection(PolyCollection(parts, facecolors="tab:red", alpha=0.18, lw=0, label=label), autolim=False)


def _draw_enemies(ax, enemies: EnemyState) -> None:
    e, h = enemies.pos, enemies.heading
    ax.scatter(e[:, 0], e[:, 1], c="tab:red", s=30, zorder=5, label="enemies")
    ax.quiver(e[:, 0], e[:, 1], np.cos(h), np.sin(h), color="tab:red", scale=25, zorder=5)


def _draw_tracks(ax, world: World, t: int) -> None:
    """Each enemy's path up to step t."""
    if t < 1 or not len(world.enemy_pos):
        return
    tracks = np.stack([pos for pos, _ in world.enemy_trace[: t + 1]], axis=1)  # (M, t + 1, 2)
    ax.add_collection(LineCollection(tracks, colors="tab:red", lw=0.8, alpha=0.45, linestyles=":", zorder=2,
                                     gid="enemy-tracks"))
    ax.plot([], [], color="tab:red", lw=0.8, alpha=0.45, ls=":", label="enemy tracks")


def _draw_path(ax, world: World, t: int) -> None:
    """The agent's path up to step t, red where an enemy saw it."""
    traj = np.asarray(world.trajectory[: t + 1])
    if len(traj) > 1:
        # Segment i ends at the position reached by step i + 1, when exposure was checked.
        exposed = np.asarray(world.exposed_trace[1 : t + 1], dtype=bool)
        segs = np.stack([traj[:-1], traj[1:]], axis=1)
        colors = np.where(exposed[:, None], [SEEN_RGBA], [UNSEEN_RGBA])
        ax.add_collection(LineCollection(segs, colors=colors, lw=2, zorder=4))
    ax.plot([], [], color=UNSEEN_RGBA, lw=2, label="path, unseen")
    ax.plot([], [], color=SEEN_RGBA, lw=2, label="path, seen")


def _draw_sight_lines(ax, world: World, steps: list[int], lw: float = 0.7, alpha: float = 0.5) -> None:
    """A line from each enemy that saw the agent to the agent, at each of `steps`."""
    lines = []
    for t in steps:
        agent = world.trajectory[t]
        enemies = _enemies_at(world, t)
        for i in np.flatnonzero(seen_by(agent[None, :], enemies, world.obstacles)[0]):
            lines.append([enemies.pos[i], agent])
    if lines:
        ax.add_collection(LineCollection(lines, colors=[SEEN_RGBA], lw=lw, alpha=alpha, zorder=8))
        ax.plot([], [], color=SEEN_RGBA, lw=lw, alpha=alpha, label="line of sight (seen)")


def _draw_agent(ax, world: World, t: int) -> None:
    ax.add_patch(plt.Circle(world.trajectory[t], world.cfg.agent_radius, fc="white", ec="tab:blue", lw=1.5, zorder=7,
                            label="agent"))


def _draw_candidates(ax, cands: Candidates) -> None:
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


def _draw_subgoals(ax, subgoals: list[np.ndarray], label: str = "chosen subgoals", size: float = 140,
                   alpha: float = 1.0) -> None:
    if subgoals:
        sg = np.asarray(subgoals)
        ax.scatter(sg[:, 0], sg[:, 1], marker="*", c="gold", edgecolors="k", s=size, zorder=7, alpha=alpha,
                   label=label)


def _legend(ax) -> None:
    # Outside the workspace, so it never hides an enemy or an obstacle.
    ax.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=7, borderaxespad=0.0)


def draw(ax, world: World, subgoals: list[np.ndarray] | None = None, cands: Candidates | None = None, title: str = "") -> None:
    """Draw one episode onto a matplotlib axis: the enemies' tracks and their visibility polygons as they are
    now, the agent's path coloured by exposure (red where an enemy saw it) with the lines of sight of every
    fourth seen step, candidates now and the chosen subgoals."""
    _draw_map(ax, world)
    _draw_fovs(ax, world.visibility_polygons(), "enemy FoVs (now)")
    _draw_tracks(ax, world, world.t)
    _draw_enemies(ax, world.enemies)
    _draw_path(ax, world, world.t)
    _draw_sight_lines(ax, world, [t for t in range(world.t + 1) if world.exposed_trace[t]][::4])
    _draw_agent(ax, world, world.t)
    if cands is not None:
        _draw_candidates(ax, cands)
    _draw_subgoals(ax, subgoals or [])
    m = world.metrics()
    ax.set_title(
        title
        or f"map {world.map_seed} ep {world.episode_seed}, t = {world.t * world.cfg.dt:.1f} s: success {m['success']:.0f}, "
        f"collision {m['collision']:.0f}, exposure {m['exposure']:.1f} s",
        fontsize=9,
    )
    _legend(ax)


def draw_frame(ax, world: World, t: int, decisions: list[Decision]) -> None:
    """Draw what moves at step t of a finished episode onto an axis that has its map (`_draw_map`): enemies
    and their FoVs then, tracks and path so far, the lines of sight if the agent is seen, and (subgoal
    methods) the candidates of the decision in force, its chosen subgoal and the earlier ones faded."""
    enemies = _enemies_at(world, t)
    _draw_fovs(ax, visibility_polygons(enemies, world.ray_edges, world.cfg.n_rays), "enemy FoVs")
    _draw_tracks(ax, world, t)
    _draw_enemies(ax, enemies)
    _draw_path(ax, world, t)
    _draw_sight_lines(ax, world, [t], lw=1.5, alpha=0.9)
    _draw_agent(ax, world, t)
    made = [d for d in decisions if d.t <= t]
    if made:
        current = made[-1]
        target = current.candidates.points[current.chosen]
        _draw_candidates(ax, current.candidates)
        _draw_subgoals(ax, [d.candidates.points[d.chosen] for d in made[:-1]], "earlier subgoals", 60, 0.4)
        _draw_subgoals(ax, [target], "current subgoal")
        ax.plot(*np.stack([world.trajectory[t], target]).T, color="goldenrod", lw=1, ls="--", zorder=6)
    dt = world.cfg.dt
    seen = "SEEN" if world.exposed_trace[t] else "unseen"
    ax.set_title(
        f"map {world.map_seed} ep {world.episode_seed}, t = {t * dt:5.1f} s ({seen}): exposure so far "
        f"{sum(world.exposed_trace[1 : t + 1]) * dt:.1f} s",
        fontsize=9,
    )
    _legend(ax)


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


def render_gif(world: World, path: str | Path, decisions: list[Decision] | None = None, fps: int = 8,
               max_frames: int = 160, dpi: int = 80) -> Path:
    """Write a finished episode as an animated GIF: at most `max_frames` frames evenly over its steps, the
    first and the last included, played at `fps`."""
    steps = np.unique(np.linspace(0, world.t, min(max_frames, world.t + 1)).round().astype(int)).tolist()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig, ax = plt.subplots(figsize=(7.6, 6))
    # A fixed layout: tight_layout per frame would make the axes jump as the legend changes.
    fig.subplots_adjust(left=0.06, right=0.77, bottom=0.06, top=0.94)
    _draw_map(ax, world)
    # The map stays; what moves is redrawn each frame (about twice as fast as clearing the axis: its ticks stay).
    static = set(ax.get_children())
    writer = PillowWriter(fps=fps)
    with writer.saving(fig, str(path), dpi):
        for t in steps:
            for artist in [a for a in ax.get_children() if a not in static]:
                artist.remove()
            draw_frame(ax, world, t, decisions or [])
            writer.grab_frame()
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
