"""What the `imagined` feature schema prices (common/features.py): the hiding tracker's own route through
each candidate, against draws of the enemies' dynamics.

The rollout oracle is seen less than `route` because it knows two things via_seen does not (docs/method.md):
the path its tracker will take, and how the enemies move (obstacle repulsion, wall bounces, a heading that
drifts). `Imagination` gives a selector both from what the robot knows, without the simulator:

- `routes`: one agent per candidate, all planned at once by the hiding tracker (`HidingTracker.plan_many`)
  and moved by the shared integrator alone (p <- p + dt v, v <- sat(beta v + (1 - beta) u); no contact
  solver, the tracker keeps off the obstacles). Each heads for its candidate for one decision period, then
  for the goal, with the enemies moved on at constant velocity as the tracker plans; `imagine_steps` steps
  are simulated, then the route goes straight on to the goal at the speed cap.
- `enemy_futures`: `draws` draws of the world's enemy dynamics (`actors.world.enemy_step`, fresh heading
  noise from the generator it is given) over the 15 s of `VIA_TIMES`, shared by every candidate.

The routes are the hiding tracker's whichever tracker drives (the potential field of a `tracker = "pf"`
pipeline, lstm-mpc's MPPI): there they model where the robot goes rather than replay its controller.

bench/route_knowledge.py measured the same pricing with a pymunk clone per candidate (1.6 s of CPU per
episode); this one is what an actor can afford, measured in docs/method.md.
"""

from __future__ import annotations

import math

import numpy as np

from actors.tracker import HidingTracker
from actors.world import enemy_step
from common.candidates import Candidates
from common.config import TrackerConfig, WorldConfig
from common.features import VIA_TIMES, Imagined
from common.geometry import EnemyState, Obstacles

#: Seconds between two priced times of VIA_TIMES.
VIA_STEP = VIA_TIMES[1] - VIA_TIMES[0]


class Imagination:
    """Imagined routes and enemy futures in one map (see the module docstring)."""

    def __init__(
        self,
        tracker: TrackerConfig,
        world: WorldConfig,
        obstacles: Obstacles,
        imagine_steps: int,
        draws: int,
        rng: np.random.Generator,
    ):
        if imagine_steps < 1 or draws < 1:
            raise ValueError(f"need imagine_steps >= 1 and draws >= 1, got {imagine_steps} and {draws}")
        self.world = world
        self.obstacles = obstacles
        self.tracker = HidingTracker(tracker)
        self.tracker.bind(world, obstacles)
        self.rng = rng
        self.draws = draws
        self.every = max(1, round(VIA_STEP / world.dt))
        """World steps between two priced times."""
        self.horizon_steps = self.every * len(VIA_TIMES)
        self.imagine_steps = min(imagine_steps, self.horizon_steps)

    def __call__(
        self,
        cands: Candidates,
        position: np.ndarray,
        velocity: np.ndarray,
        goal: np.ndarray,
        enemies: EnemyState,
        enemy_velocity: np.ndarray,
        hold: int,
    ) -> Imagined:
        """The `Imagined` of the valid candidates (the others cannot be chosen)."""
        slots = np.flatnonzero(cands.mask)
        points, arrive = self.routes(position, velocity, cands.approach[slots], goal, enemies, enemy_velocity, hold)
        tracks, headings = self.enemy_futures(enemies)
        return Imagined(slots, points, arrive, tracks, headings)

    def routes(
        self,
        position: np.ndarray,
        velocity: np.ndarray,
        approach: np.ndarray,
        goal: np.ndarray,
        enemies: EnemyState,
        enemy_velocity: np.ndarray,
        hold: int,
    ) -> tuple[np.ndarray, np.ndarray]:
        """((N, T, 2), (N,)): where each imagined route is at `VIA_TIMES`, and when it reaches the goal (s).
        The tracker aims at approach[n] for `hold` steps, then at the goal; a route stays at the goal once
        there."""
        cfg, tracker = self.world, self.tracker
        dt, goal = cfg.dt, np.asarray(goal, dtype=float)
        approach = np.asarray(approach, dtype=float).reshape(-1, 2)
        N = len(approach)
        p = np.repeat(np.asarray(position, dtype=float).reshape(1, 2), N, axis=0)
        v = np.repeat(np.asarray(velocity, dtype=float).reshape(1, 2), N, axis=0)
        points = np.empty((N, len(VIA_TIMES), 2))
        arrive = np.full(N, np.nan)
        going = np.ones(N, dtype=bool)
        v_target = np.zeros((N, 2))
        planned = -math.inf
        for k in range(1, self.imagine_steps + 1):
            # As `HidingTracker.steer`: a plan is held for replan_steps steps, and a new aim is planned at once.
            if going.any() and (k - planned >= tracker.cfg.replan_steps or k == hold + 1):
                aims = approach if k <= hold else np.broadcast_to(goal, approach.shape)
                moved = enemies.moved(enemy_velocity * ((k - 1) * dt))
                idx = np.flatnonzero(going)
                targets = np.array([tracker.route(p[i], aims[i]) for i in idx])
                v_target[idx] = tracker.plan_many(p[idx], v[idx], targets, moved, enemy_velocity)
                planned = k
            step_v = tracker.dynamics.step(v, tracker.dynamics.command(v_target, v))
            p = np.where(going[:, None], p + dt * v, p)
            v = np.where(going[:, None], step_v, 0.0)
            reached = going & (np.hypot(p[:, 0] - goal[0], p[:, 1] - goal[1]) <= cfg.goal_radius)
            arrive[reached] = k * dt
            going &= ~reached
            if k % self.every == 0:
                points[:, k // self.every - 1] = p
        # Straight on at the speed cap from where the imagined run stopped (arrived routes stay put).
        done = self.imagine_steps // self.every
        t0 = self.imagine_steps * dt
        rest = goal - p
        left = np.hypot(rest[:, 0], rest[:, 1])
        walked = np.minimum(cfg.v_max * (np.asarray(VIA_TIMES[done:]) - t0)[None], left[:, None])  # (N, T - done)
        ahead = p[:, None] + (walked / np.maximum(left, 1e-9)[:, None])[..., None] * rest[:, None]
        points[:, done:] = np.where(going[:, None, None], ahead, p[:, None])
        arrive = np.where(going, t0 + left / cfg.v_max, arrive)
        return points, arrive

    def enemy_futures(self, enemies: EnemyState) -> tuple[np.ndarray, np.ndarray]:
        """((D, T, M, 2), (D, T, M)): the enemies' positions and headings at `VIA_TIMES` in each of D draws of
        their dynamics from now."""
        cfg, obstacles = self.world, self.obstacles
        D, M, T = self.draws, enemies.count, len(VIA_TIMES)
        tracks, headings = np.empty((D, T, M, 2)), np.empty((D, T, M))
        if M == 0:
            return tracks, headings
        noise = self.rng.normal(0.0, cfg.enemy_turn_std, (self.horizon_steps, D, M)).tolist()
        start = [(float(x), float(y), float(h)) for (x, y), h in zip(enemies.pos.tolist(), enemies.heading.tolist())]
        for d in range(D):
            state = list(start)
            for k in range(self.horizon_steps):
                turn = noise[k][d]
                state = [enemy_step(cfg, obstacles, x, y, h + turn[m]) for m, (x, y, h) in enumerate(state)]
                if (k + 1) % self.every == 0:
                    t = (k + 1) // self.every - 1
                    tracks[d, t] = [(x, y) for x, y, _ in state]
                    headings[d, t] = [h for _, _, h in state]
        return tracks, headings
