"""Configuration: one documented dataclass per role, loadable from TOML and overridable on the command line.

Every default here is the SPEC's (``../shared/SPEC.md``); numbers marked *(authors' code)* there are kept so
results stay comparable with the paper. Field docstrings are what ``--help`` prints (tyro reads them).
"""

from __future__ import annotations

import dataclasses
import math
import tomllib
import types
import typing
from pathlib import Path
from typing import Any, TypeVar

from common.world_presets import PRESETS, preset_world, train_counts

T = TypeVar("T")


class ConfigError(ValueError):
    """A config file or override that does not fit its dataclass."""


@dataclasses.dataclass
class WorldConfig:
    """The 2D world: bounds, agent, obstacles, enemies and their sensing (SPEC section 1)."""

    preset: str = "default"
    """The named tier these values came from: 'default', 'dense', 'swarm', 'fast' or 'mixed' (each map's tier
    drawn from its seed); common/world_presets.py, docs/tiers.md. Set it with --world PRESET, which applies
    the tier's values first so that other world options given with it still win."""
    bounds: tuple[float, float, float, float] = (-5.0, -5.0, 15.0, 15.0)
    """Workspace as (xmin, ymin, xmax, ymax) in m; walls stand at these bounds."""
    dt: float = 0.25
    """Low-level time step in s."""
    max_steps: int = 1000
    """Episode cap in low-level steps; reaching it is a truncation, not a terminal."""
    start: tuple[float, float] = (-4.0, -4.0)
    """Agent start position in m."""
    goal: tuple[float, float] = (14.0, 14.0)
    """Goal position in m."""
    goal_radius: float = 1.0
    """Success when the agent centre is within this distance of the goal (m)."""
    agent_radius: float = 0.3
    """Radius of the agent disc (m)."""
    v_max: float = 1.0
    """Speed cap shared by every method (m/s)."""
    smoothing: float = 0.9
    """Velocity smoothing beta: v <- sat(beta v + (1 - beta) u), shared by every method."""
    n_obstacles: tuple[int, int] = (6, 6)
    """Obstacle count drawn uniformly from this inclusive range (training uses (4, 10))."""
    obstacle_radius: tuple[float, float] = (0.5, 2.0)
    """Obstacle circumradius range (m)."""
    obstacle_vertices: tuple[int, int] = (3, 5)
    """Vertex count range per obstacle (inclusive)."""
    start_goal_clearance: float = 2.0
    """Obstacles keep at least this distance from start and goal (m)."""
    n_enemies: tuple[int, int] = (5, 5)
    """Enemy count drawn uniformly from this inclusive range (training uses (3, 7))."""
    enemy_speed: float = 0.3
    """Enemy speed (m/s)."""
    enemy_turn_std: float = 0.1
    """Standard deviation of the random heading change per step (rad)."""
    enemy_spawn_clearance: float = 3.0
    """Enemies spawn at least this far from the agent start (m)."""
    enemy_obstacle_repulsion: float = 0.8
    """Enemies turn away from obstacles closer than this (m)."""
    fov_aperture_deg: float = 60.0
    """Full aperture of an enemy's sector FoV (deg)."""
    fov_aperture_jitter: float = 0.1
    """Per-enemy aperture jitter, U(-j, j) rad."""
    fov_range: float = 5.0
    """Range of the sector FoV (m)."""
    ring_range: float = 1.5
    """Range of the 360 deg proximity ring (m)."""
    n_rays: int = 120
    """Rays cast per visibility polygon (over the sector; the ring gets a quarter as many)."""
    end_on_collision: bool = False
    """End the episode at the first contact (the authors' code lets it go on)."""


@dataclasses.dataclass
class CandidateConfig:
    """Candidate subgoals, masking and history (SPEC section 2)."""

    generator: str = "paper"
    """Candidate generator: 'paper' (obstacle centroids + goal, SPEC section 2; the default, as the cover
    points buy nothing over it with the hiding tracker, docs/method.md) or 'cover' (the goal, the least-seen
    point around each of the nearest obstacles, a ring of free-space points); see common/candidates.py."""
    features: str = "imagined"
    """Feature schema: 'imagined' (the default: 'lookahead''s names, with the route through the candidate the
    hiding tracker's own, imagined, and priced against draws of the enemies' dynamics: `imagine_steps`,
    `imagine_draws`), 'lookahead' (the previous default: 'exposure' plus the predicted seconds seen and the
    time of the straight route through the candidate to the goal over 15 s), 'detour' (that route around the
    obstacles instead of through them), 'exposure' (an earlier default: the SPEC's 16 plus predicted path and
    cover exposure, cone margin, enemy facing, distance to goal) or 'paper' (the SPEC's 16); see
    common/features.py, measured in docs/method.md."""
    feature_heading_spread: tuple[float, ...] = ()
    """exposure features: the enemy heading hypotheses path_seen and stay_seen predict with, in standard
    deviations of the world's heading drift, as the hiding tracker's `heading_spread` (then each is a mean
    chance of being seen). () = enemies moved on at constant velocity (each the share of times seen): the
    default, and what checkpoints recorded before this option were trained with; -1 0 1 is measured in
    docs/method.md."""
    imagine_steps: int = 24
    """imagined features: low-level steps of the hiding tracker simulated per candidate route (24 = 6 s; the
    route goes straight on to the goal after them; measured in docs/method.md)."""
    imagine_draws: int = 4
    """imagined features: draws of the enemies' dynamics each route is priced against (averaged)."""
    wait: bool = False
    """paper: also offer 'wait' in slot 1 (the agent's position; masked while the agent is in the FoV union):
    for H steps the tracker holds wherever the agent is, moving only to leave a cone. Measured in
    docs/method.md, not the default."""
    max_candidates: int = 9
    """C: candidates per decision, padded with a validity mask (the paper's 9; 15 suits 'cover')."""
    history: int = 3
    """k: decisions of memory per candidate sequence (k = 1 is the memory-less ablation)."""
    history_mode: str = "chosen"
    """'chosen': last k-1 chosen subgoals then candidate i (authors' code); 'tile': the paper's literal tiling."""
    min_distance: float = 2.0
    """Mask obstacle candidates closer than this to the agent (m); the goal is never masked for this."""
    duplicate_distance: float = 1.0
    """Mask a candidate closer than this to an earlier one (m)."""
    approach_margin: float = 0.2
    """Approach point = nearest boundary point pushed out by agent radius plus this (m)."""
    subgoal_reached: float = 2.0
    """A subgoal is reached within this distance of its centroid (m)."""
    approach_reached: float = 0.5
    """... or within this distance of its approach point (m)."""
    decision_steps: int = 8
    """H: the high level re-decides after at most this many low-level steps (paper: 20; 8 by measurement,
    docs/evaluation.md: enemy headings drift ~26 deg in 5 s, about the cone's half-angle)."""
    ring_points: int = 8
    """cover: free-space points on a ring around the agent (directions fixed in the world frame)."""
    ring_radius: float = 2.5
    """cover: radius of that ring (m)."""
    cover_angles: int = 8
    """cover: points tried around each obstacle (rays from its centroid); the least seen one is offered."""
    cover_margin: float = 0.3
    """cover: gap (m) between the disc and the obstacle surface at a cover point, and the least clearance of
    any offered point."""
    cover_range: float = 8.0
    """cover: obstacles whose surface is farther than this from the agent offer no cover point (m)."""
    cover_times: tuple[float, ...] = (0.0, 1.0, 2.0, 3.0, 4.0)
    """cover: times (s) at which predicted enemies are tested against the points around an obstacle."""
    cover_detour_weight: float = 0.05
    """cover: per m of detour (agent -> point -> goal minus agent -> goal), against the share of times seen,
    when picking an obstacle's point."""
    max_detour: float = 10.0
    """cover: mask points whose detour exceeds this (m)."""


@dataclasses.dataclass
class RewardConfig:
    """Per-low-level-step reward terms (SPEC section 3; the defaults are the authors' code's but for the prices
    of a seen step and a contact: PAPER_PRICES has the paper's).

    shaping 'goal' (the default) pays potential-based shaping on the goal distance instead of the paper's
    per-leg progress and subgoal bonus, which pay for detours (about 73 per episode under uniform choice
    against 24.6 for the direct route): gamma Phi(s') - Phi(s) with Phi = w_potential (D - d_goal), D the
    workspace diagonal, which leaves the optimal policy unchanged (Ng et al., ICML 1999). The constant D
    keeps Phi >= 0: with Phi = -d_goal alone, standing still would earn (1 - gamma) d_goal per step, more
    than the time penalty far from the goal, and greedy policies learned to wait."""

    shaping: str = "goal"
    """'goal': potential-based shaping on the goal distance, no w_progress, w_goal_progress or b_subgoal
    terms; 'paper': those three terms as SPEC section 3 writes them."""
    w_potential: float = 1.0
    """shaping 'goal': Phi = w_potential * (D - d_goal) (per m)."""

    w_progress: float = 1.0
    """shaping 'paper': weight of subgoal progress d_{t-1}^sub - d_t^sub (per m)."""
    w_goal_progress: float = 0.5
    """shaping 'paper': weight of goal progress (per m)."""
    w_exposed: float = 30.0
    """Penalty per step in which the agent is seen. The paper's 2.0 (PAPER_PRICES) makes the reward sum prefer
    shorter, more seen routes to the rule's; it ties the two near 36 (docs/method.md, "A seen second priced as
    the rule's detours buy it"). Two seeds at 30 are seen 0.040 s less than two at 2.0, at the same success."""
    w_collision: float = 15.0
    """Penalty per step in contact (the paper's 5.0): the threefold price tried first with w_exposed 6 and kept
    at 30, so the two priced runs differ only in w_exposed."""
    w_time: float = 0.1
    """Penalty per step."""
    b_subgoal: float = 3.0
    """shaping 'paper': bonus on reaching the subgoal."""
    b_goal: float = 200.0
    """Bonus on reaching the goal."""
    p_fail: float = -200.0
    """Added on timeout."""
    gamma: float = 0.99
    """Per-low-level-step discount; a decision of tau steps carries gamma^tau."""


@dataclasses.dataclass
class ControllerConfig:
    """Potential-field controller: F = w_d F_des + w_o F_obs + w_e F_enemy + w_a F_ant + w_s F_esc."""

    w_des: float = 1.0
    """Weight of attraction to the subgoal."""
    w_obs: float = 1.0
    """Weight of obstacle and wall repulsion."""
    w_enemy: float = 1.0
    """Weight of repulsion from enemies that see the agent now."""
    w_ant: float = 1.0
    """Weight of anticipatory repulsion from enemies' predicted FoVs."""
    w_esc: float = 0.6
    """Weight of the escape term that breaks local minima."""
    obstacle_influence: float = 1.5
    """Obstacles farther than this from the agent's surface exert no force (m)."""
    cover_influence: float = 0.5
    """Influence distance (m) of the obstacle chosen as cover: it repels only this close, so the agent
    settles within reach of the approach point (approach_margin = 0.2 m off the surface)."""
    obstacle_gain: float = 2.0
    """Gain of the obstacle repulsion (1/d - 1/d0)/d^2 law."""
    enemy_gain: float = 1.5
    """Magnitude of the push out of a seeing enemy's FoV."""
    horizon: float = 3.0
    """Anticipation horizon over which enemy FoVs are predicted (s)."""
    horizon_samples: int = 3
    """Predicted enemy poses sampled over the horizon."""
    ant_gain: float = 0.8
    """Magnitude of the anticipatory repulsion per predicted FoV containing the agent."""
    stuck_window: int = 12
    """Low-level steps over which progress is measured to detect a local minimum."""
    stuck_progress: float = 0.3
    """Less displacement than this over the window (m) counts as stuck."""
    escape_steps: int = 12
    """Steps the escape term stays on once triggered."""


@dataclasses.dataclass
class TrackerConfig:
    """The hiding tracker (actors/tracker.py), the default's low-level controller: a fan of velocity targets
    rolled out over a short horizon, costed by progress, predicted exposure, obstacles and smoothness."""

    directions: int = 12
    """Headings in the fan (each at the speed cap, and at half of it with `half_speed`, plus a stop)."""
    half_speed: bool = False
    """Also try every heading at half the speed cap."""
    exposure_times: tuple[float, ...] = (0.5, 1.0, 1.5, 2.0, 3.0, 4.0, 5.0)
    """Times (s) at which rollout points are tested against predicted enemies; the last is the rollout
    horizon: long enough to see a cone sweep toward the agent (enemy headings drift ~26 deg in 5 s)."""
    heading_spread: tuple[float, ...] = (-1.0, 0.0, 1.0)
    """Enemy heading hypotheses for the exposure test, in standard deviations of the heading drift the world
    draws (enemy_turn_std per step, so sigma(t) = enemy_turn_std sqrt(t / dt)): each value z is a track
    turning so that its heading is off by z sigma(t) at time t, all equally weighted, and a point's cost is
    the chance that any enemy sees it. () = enemies moved on at constant velocity alone (the tracker of
    checkpoints recorded before this option)."""
    replan_steps: int = 2
    """Low-level steps a planned velocity target is held (the command still follows it every step)."""
    contact_horizon: float = 1.5
    """Seconds of each rollout tested for obstacle proximity and contact."""
    response: float = 0.75
    """Per-step share of the old velocity left when tracking a constant velocity target (the first-order
    model of the smoothed, bounded integrator the rollouts use)."""
    w_progress: float = 1.0
    """Weight of the progress term (1 = no progress toward the subgoal, 0 = full speed straight at it)."""
    w_exposure: float = 24.0
    """Weight of the time-weighted fraction of rollout points predicted seen."""
    w_obstacle: float = 2.0
    """Weight of the mean squared hinge max(0, 1 - gap / safe_gap)^2."""
    collision_cost: float = 10.0
    """Added for a rollout whose disc would touch an obstacle or wall."""
    safe_gap: float = 0.3
    """Gap (m) between the disc and obstacles below which proximity costs."""
    w_smooth: float = 0.05
    """Weight of the squared change from the current velocity ((m/s)^2)."""
    command_limit: float = 2.0
    """|u| bound as a multiple of v_max (the potential field's attraction uses the same)."""
    corner_margin: float = 0.5
    """With an obstacle in the straight way, steer for its corner pushed out by the disc plus this (m)."""


@dataclasses.dataclass
class ZenohConfig:
    """Zenoh session: where the learner listens, where actors connect, the key namespace."""

    namespace: str = "haven/default"
    """Prefix of every key expression, so several runs can share one Zenoh network."""
    endpoint: str = "tcp/127.0.0.1:7457"
    """Where the learner listens and actors connect."""
    mode: str = "peer"
    """Zenoh mode: 'peer' (default, embedded) or 'client' (through a router)."""
    connect: tuple[str, ...] = ()
    """Endpoints to connect to (e.g. a router): the learner connects to them in addition to listening on
    --endpoint; actors connect to them instead of --endpoint. Empty = actors connect to --endpoint."""
    config_file: str = ""
    """A Zenoh JSON5 config file (router, TLS, auth; see deploy/); overrides the fields above when set."""


@dataclasses.dataclass
class ModelConfig:
    """The Q-network (SPEC section 3). Stored with every weights message and checkpoint."""

    arch: str = "dtqn"
    """'dtqn' (HAVEN's transformer) or 'lstm' (the LSTM baselines: d_model = LSTM width, n_layers = stacked
    LSTM layers, dim_feedforward = head width, n_heads unused); see common/lstm_model.py."""
    features: str = "imagined"
    """Feature schema the network reads (common/features.py): its names fix the normalization. The learner
    sets it (and n_features) from the env its method trains in."""
    n_features: int = 23
    """Per-candidate feature size: the schema's length (exposure 21, lookahead, detour and imagined 23, paper 16)."""
    history: int = 3
    """k: sequence length; must equal CandidateConfig.history."""
    d_model: int = 64
    """Embedding width."""
    n_layers: int = 2
    """Causal self-attention layers (2 to 3)."""
    n_heads: int = 4
    """Attention heads."""
    dim_feedforward: int = 128
    """Width of each layer's feed-forward block."""
    dropout: float = 0.0
    """Dropout inside the transformer (0 keeps online and target passes deterministic)."""
    route_advice: float = 0.0
    """Look-ahead advice (Wiewiora et al., ICML 2003): Q = the DTQN's output - route_advice * each candidate's
    route cost (via_seen + 0.1 via_time, common.features.route_cost), so the DTQN learns the correction to
    the route rule's price, which state-action potential-based shaping leaves the optimal policy unchanged
    by, and the untrained network (its head starts at zero) chooses as the rule does. 8 = w_exposed / dt
    at the paper's w_exposed (2), the price of a second seen it was tried with; 0 (the default) is off. Needs a
    route schema (lookahead, detour, imagined) and the DTQN."""


@dataclasses.dataclass
class DQNConfig:
    """Double-DQN update (SPEC section 3)."""

    lr: float = 1e-3
    """Adam learning rate."""
    batch_size: int = 64
    """Transitions per update."""
    loss: str = "mse"
    """'mse' (paper) or 'huber'."""
    huber_delta: float = 10.0
    """Huber transition point when loss = 'huber'."""
    grad_clip: float = 10.0
    """Global gradient-norm clip."""
    target_update: str = "hard"
    """'hard' copy every target_period updates, or 'polyak' averaging every update."""
    target_period: int = 500
    """Updates between hard target copies."""
    polyak_tau: float = 0.005
    """Polyak coefficient when target_update = 'polyak'."""


@dataclasses.dataclass
class DemoConfig:
    """Demonstrations seeding training, as in DQfD (Hester et al., 2018): a fixed set of a demonstrator's
    decisions mixed into every batch, with a large-margin loss on them. By default the learner records route's
    decisions (the rule over the actor's feature schema) before it trains; `--demos.route-episodes 0` trains
    without demonstrations, as every run before this default did."""

    path: str = ""
    """Demonstration file written by `python -m actors.demos` (the oracle's or route's decisions): the run's
    demonstrations instead of the ones it would record (--demos.route-episodes); empty = record them."""
    ratio: float = 0.25
    """Fraction of each batch drawn uniformly from the demonstrations (the rest from the prioritized replay)."""
    margin: float = 0.8
    """Margin l of the supervised loss max_a [Q(h, a) + l [a != a_E]] - Q(h, a_E), over valid candidates."""
    weight: float = 10.0
    """Weight of that loss, averaged over a batch's demonstrations, beside the TD loss (10: docs/method.md,
    "Route's demonstrations")."""
    pretrain_updates: int = 2_000
    """Updates on demonstrations alone before any actor data is used (DQfD's pre-training), in a run that has
    demonstrations. The actors start after them, and they count against --max-minutes."""
    route_episodes: int = 600
    """Episodes of route's decisions the learner records before it trains, into RUN_DIR/demos/route.npz
    (`python -m actors.demos --demonstrator route` as a child process; a resumed run reuses the file); the
    recording counts against --max-minutes. 0 = none. None are recorded with --demos.path, nor for a method
    route cannot teach: haven-paper (the paper's configuration trains as the paper did), lstm (it commands
    headings) or a feature schema route does not read."""
    workers: int = 2
    """Worker processes recording those episodes."""


@dataclasses.dataclass
class ReplayConfig:
    """Prioritized replay (SPEC section 3), independent of the learner."""

    capacity: int = 200_000
    """Transitions kept; the oldest are overwritten."""
    alpha: float = 0.6
    """Priority exponent."""
    beta_start: float = 0.4
    """Initial importance-sampling exponent."""
    beta_end: float = 1.0
    """Final importance-sampling exponent."""
    beta_updates: int = 50_000
    """Updates over which beta anneals linearly."""
    priority_eps: float = 1e-3
    """Added to |TD error| so no transition gets zero priority."""
    min_size: int = 1_000
    """Transitions needed before learning starts."""
    samples_per_insert: float = 16.0
    """Target ratio of sampled to inserted transitions."""
    spi_tolerance: float = 0.5
    """Allowed relative deviation from samples_per_insert before updates (or inserts) wait."""


@dataclasses.dataclass
class EnvConfig:
    """Everything that defines a HavenNav environment (evaluation defaults: 6 obstacles, 5 enemies)."""

    world: WorldConfig = dataclasses.field(default_factory=WorldConfig)
    candidates: CandidateConfig = dataclasses.field(default_factory=CandidateConfig)
    reward: RewardConfig = dataclasses.field(default_factory=RewardConfig)
    controller: ControllerConfig = dataclasses.field(default_factory=ControllerConfig)
    """The potential-field controller (tracker 'pf', and the pf-fov baseline)."""
    tracker: str = "hiding"
    """Low-level tracker of the subgoal methods: 'hiding' (the default, actors/tracker.py) or 'pf' (the
    paper's potential field, actors/controller.py)."""
    hiding: TrackerConfig = dataclasses.field(default_factory=TrackerConfig)
    """The hiding tracker."""


TRACKERS = ("hiding", "pf")

PAPER_PRICES = {"w_exposed": 2.0, "w_collision": 5.0}
"""The paper's prices of a seen step and a contact (SPEC section 3), the default's until it moved to 30 and 15:
the networks trained before then were trained at these."""


def paper_env(env: EnvConfig) -> EnvConfig:
    """SPEC sections 2-3 exactly as written, on `env`'s world (SPEC section 7's `paper` configuration):
    obstacle centroids + goal (C = 9), the 16-D schema, the paper's reward (its shaping and PAPER_PRICES,
    whatever `env` prices), H = 20, the potential field."""
    candidates = dataclasses.replace(
        env.candidates, generator="paper", features="paper", wait=False, max_candidates=9, decision_steps=20
    )
    reward = dataclasses.replace(env.reward, shaping="paper", **PAPER_PRICES)
    return dataclasses.replace(env, candidates=candidates, reward=reward, tracker="pf")


PAPER_METHODS = ("haven-paper",)
"""Methods that run (and train) in the `paper` configuration whatever the env config says."""


HEADING_METHODS = ("lstm",)
"""Methods that act in the heading env (actors/heading_env.py): 9 heading actions, 16 features each."""


def method_env(policy: str, env: EnvConfig) -> EnvConfig:
    """The env a method runs in: the paper configuration for PAPER_METHODS; for HEADING_METHODS 9 slots of
    16 features (the heading env's actions); `env` for every other."""
    if policy in PAPER_METHODS:
        return paper_env(env)
    if policy in HEADING_METHODS:
        return dataclasses.replace(env, candidates=dataclasses.replace(env.candidates, max_candidates=9, features="paper"))
    return env


@dataclasses.dataclass
class ActorConfig:
    """`python -m actors`: run --episodes of a method locally on evaluation maps and print the metrics, or with
    --train run N training actors that connect to the learner."""

    policy: str = "haven"
    """Method: haven, haven-k1, lstm, lstm-mpc, encomp, pf-fov, vfh, dwa, greedy, mppi (see actors/policies).
    Training actors build the env this method trains in (actors.rollout.make_env)."""
    checkpoint: str = ""
    """Local run: trained weights (a learner checkpoint or weights file), needed by a learned policy."""
    train: bool = False
    """Instead of a local run, run training actors for the learner at --endpoint until stopped.
    With --evaluator: the learner's training evaluator."""
    episodes: int = 10
    """Local run: episodes to run (one per map seed from --map-seed-start)."""
    map_seed_start: int = 0
    """Local run: first map seed (0..99 are the evaluation maps)."""
    episode_seed: int = 0
    """Local run: episode seed (enemy spawns and motion)."""
    render: str = ""
    """Local run: write a PNG of the first episode here."""
    render_video: str = ""
    """Local run: write an animated GIF of the first episode here (enemies with their FoVs over time, the
    agent, and for subgoal methods the candidates and chosen subgoals)."""
    num: int = 1
    """Training: actor processes to run."""
    actor_id: str = ""
    """Training: stable id of the first actor (others get -1, -2, ...); empty = '<hostname>-<pid>'."""
    seed: int = 0
    """Training: base seed of the actors' draws (maps, episodes, exploration)."""
    train_map_seeds: tuple[int, int] = (1000, 1_000_000)
    """Training maps are drawn from this half-open range (disjoint from evaluation 0..99, validation 100..199)."""
    train_obstacles: tuple[int, int] = (4, 10)
    """Training obstacle count range (SPEC: randomized 4 to 10)."""
    train_enemies: tuple[int, int] = (3, 7)
    """Training enemy count range (SPEC: randomized 3 to 7)."""
    epsilon_start: float = 1.0
    """Exploration at the first decision."""
    epsilon_end: float = 0.08
    """Exploration after the decay."""
    epsilon_decay: int = 20_000
    """Decisions (per actor) over which epsilon decays linearly."""
    epsilon_offset: int = 0
    """Decisions to count as already made on that schedule (a resumed learner's spawned actors continue the
    run's schedule instead of exploring from epsilon_start again)."""
    apex_spread: bool = False
    """With N >= 2 actors, give actor i the fixed Ape-X epsilon 0.4^(1 + 7 i / (N - 1)) instead of the decay."""
    publish_batch: int = 32
    """Transitions per published batch."""
    n_step: int = 1
    """Decisions per return in a transition (n-step SMDP returns, as in Ape-X): 1 is SPEC section 3's
    one-step target; larger spans carry exposure penalties back faster, at the bias of epsilon's actions."""
    max_buffered: int = 20_000
    """Transitions kept while the learner is away; the oldest beyond this are dropped and counted."""
    evaluator: bool = False
    """Training: instead of exploring, run greedy episodes on eval_maps with the newest weights every
    eval_minutes and publish them (epsilon 0), the learner's periodic held-out evaluation."""
    eval_maps: tuple[int, int] = (100, 150)
    """Validation map seeds [start, stop): never used for training nor by the final protocol (0..99)."""
    eval_minutes: float = 3.0
    """Evaluator: minutes between evaluation rounds."""
    parent_pid: int = 0
    """Training: exit when the process with this pid (the launcher, e.g. the learner) is gone; 0 = no check."""
    env: EnvConfig = dataclasses.field(default_factory=EnvConfig)
    """The environment (evaluation defaults; training widens the counts as above)."""
    zenoh: ZenohConfig = dataclasses.field(default_factory=ZenohConfig)
    """Zenoh session."""


@dataclasses.dataclass
class LearnerConfig:
    """`python -m learner`: replay, Double-DQN updates, weight broadcast, checkpoints, MCAP log, metrics."""

    run_dir: str = "runs/haven"
    """Checkpoints, MCAP log, metrics (TensorBoard + CSV) and the run record go here."""
    spawn_actors: int = 0
    """Start this many local actor processes (one command trains on one machine)."""
    serial: bool = False
    """Debug mode: one actor and the learner in this process, same components, no Zenoh."""
    max_minutes: float = 0.0
    """Stop cleanly (checkpoint written, log finalized) once the run has lasted this many minutes; 0 = no limit.
    The whole run counts, across --resume: a resumed run gets what its earlier parts left (as their last
    checkpoints counted)."""
    max_updates: int = 0
    """Stop cleanly after this many updates; 0 = no limit."""
    max_episodes: int = 0
    """Stop cleanly once actors have finished this many training episodes (a budget in episodes, the
    paper's unit for its learned baselines); 0 = no limit."""
    resume: bool = False
    """Continue from run_dir's last checkpoint (model, target, optimizer, counters, schedules)."""
    save_replay: bool = False
    """Also save the replay buffer with every checkpoint (run_dir/replay-<n>.npz, named inside checkpoint.pt so
    the two are one atomic pair) and restore it on --resume."""
    seed: int = 0
    """Seeds the network initialization, replay sampling and the spawned actors."""
    torch_threads: int = 1
    """Intra-op threads for torch (the learner shares 2 cores with the actors)."""
    publish_every: int = 25
    """Updates between weight broadcasts."""
    checkpoint_minutes: float = 5.0
    """Minutes between checkpoints (one is always written at a clean stop)."""
    snapshot_every: int = 10000
    """Also keep the online network every this many updates, the untrained one and the last, as
    run_dir/snapshots/update-<n>.pt (about 0.3 MB each): `python -m actors.curve --run-dir RUN_DIR`
    measures the learning curve from them on more units than the evaluator's rounds can afford; 0 = none."""
    evaluator: bool = True
    """With --spawn-actors, also run an evaluator process (greedy episodes on actor.eval_maps)."""
    progress_seconds: float = 10.0
    """Seconds between progress lines and stats messages."""
    log_transitions: bool = True
    """Record every accepted transition and episode in the run's MCAP log."""
    log_max_mb: float = 256.0
    """MCAP file size (MiB) at which the log rotates to a new file."""
    model: ModelConfig = dataclasses.field(default_factory=ModelConfig)
    """The DTQN (model.history must equal actor.env.candidates.history)."""
    dqn: DQNConfig = dataclasses.field(default_factory=DQNConfig)
    """The Double-DQN update."""
    replay: ReplayConfig = dataclasses.field(default_factory=ReplayConfig)
    """Prioritized replay."""
    demos: DemoConfig = dataclasses.field(default_factory=DemoConfig)
    """Demonstrations seeding training (DQfD): by default 600 episodes of route's decisions, recorded first."""
    actor: ActorConfig = dataclasses.field(default_factory=ActorConfig)
    """Actors spawned by --spawn-actors or --serial, and the env used for evaluation."""
    zenoh: ZenohConfig = dataclasses.field(default_factory=ZenohConfig)
    """Zenoh session (the learner listens on zenoh.endpoint)."""


def _from_mapping(cls: type[T], data: dict[str, Any], where: str, base: T | None = None) -> T:
    """Build a dataclass from a (nested) TOML mapping over ``base`` (default: ``cls()``), rejecting unknown
    keys with a clear message."""
    if not isinstance(data, dict):
        raise ConfigError(f"{where}: expected a table, got {type(data).__name__}")
    base = cls() if base is None else base
    hints = typing.get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls)}
    kwargs: dict[str, Any] = {}
    for key, value in data.items():
        name = key.replace("-", "_")
        if name not in fields:
            raise ConfigError(f"{where}: unknown option {key!r}; known: {', '.join(sorted(fields))}")
        tp = hints[name]
        if dataclasses.is_dataclass(tp):
            kwargs[name] = _from_mapping(tp, value, f"{where}.{key}", getattr(base, name))
        else:
            kwargs[name] = _coerce(value, tp, f"{where}.{key}")
    return dataclasses.replace(base, **kwargs)


def _world_presets_in(data: dict[str, Any]) -> set[str]:
    """The ``preset`` values of every ``world`` table in a TOML mapping."""
    found = set()
    for key, value in data.items():
        if isinstance(value, dict):
            if key == "world" and isinstance(value.get("preset"), str):
                found.add(value["preset"])
            found |= _world_presets_in(value)
    return found


def has_world(cfg: Any) -> bool:
    """Whether config ``cfg`` holds a WorldConfig (what --world can set)."""
    if isinstance(cfg, WorldConfig):
        return True
    return dataclasses.is_dataclass(cfg) and any(has_world(getattr(cfg, f.name)) for f in dataclasses.fields(cfg))


def with_world(cfg: T, name: str) -> T:
    """A copy of config ``cfg`` with every WorldConfig in it set to tier ``name`` (common/world_presets.py), and
    every ActorConfig's training counts set to the tier's: what --world PRESET does before the other options."""
    if isinstance(cfg, WorldConfig):
        return preset_world(cfg, name)
    if not dataclasses.is_dataclass(cfg):
        return cfg
    changes = {f.name: with_world(getattr(cfg, f.name), name) for f in dataclasses.fields(cfg)
               if dataclasses.is_dataclass(getattr(cfg, f.name))}  # fmt: skip
    if isinstance(cfg, ActorConfig):
        spec = ActorConfig()
        changes["train_obstacles"], changes["train_enemies"] = train_counts(
            WorldConfig(), name, spec.train_obstacles, spec.train_enemies
        )
    return dataclasses.replace(cfg, **changes)


def _with_world(cfg: T, name: str, where: str = "--world") -> T:
    if not has_world(cfg):
        raise ConfigError(f"{where}: this command builds no world of its own (it sets its worlds itself)")
    if name not in PRESETS:
        raise ConfigError(f"{where} must be one of {', '.join(map(repr, PRESETS))}, got {name!r}")
    return with_world(cfg, name)


def _coerce(value: Any, tp: Any, where: str) -> Any:
    origin = typing.get_origin(tp)
    if origin in (typing.Union, types.UnionType):  # e.g. tuple[float, float] | None
        if value is None:
            return None
        members = [a for a in typing.get_args(tp) if a is not type(None)]
        return _coerce(value, members[0], where) if len(members) == 1 else value
    if origin is tuple:
        if not isinstance(value, (list, tuple)):
            raise ConfigError(f"{where}: expected a list, got {value!r}")
        args = typing.get_args(tp)
        if len(args) == 2 and args[1] is Ellipsis:
            return tuple(_coerce(v, args[0], where) for v in value)
        if len(args) != len(value):
            raise ConfigError(f"{where}: expected {len(args)} values, got {len(value)}")
        return tuple(_coerce(v, a, where) for v, a in zip(value, args, strict=True))
    if tp is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ConfigError(f"{where}: expected a number, got {value!r}")
        if not math.isfinite(value):
            raise ConfigError(f"{where}: must be finite, got {value!r}")
        return float(value)
    if tp is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(f"{where}: expected an integer, got {value!r}")
        return value
    if tp is bool:
        if not isinstance(value, bool):
            raise ConfigError(f"{where}: expected true or false, got {value!r}")
        return value
    if tp is str:
        if not isinstance(value, str):
            raise ConfigError(f"{where}: expected a string, got {value!r}")
        return value
    return value


def load_toml(cls: type[T], path: str | Path) -> T:
    """Read a TOML file into ``cls``; a missing file, bad TOML or an unknown key raises ConfigError."""
    path = Path(path)
    try:
        data = tomllib.loads(path.read_text())
    except FileNotFoundError:
        raise ConfigError(f"config file not found: {path}") from None
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{path}: not valid TOML: {exc}") from None
    presets = _world_presets_in(data)
    if len(presets) > 1:
        raise ConfigError(f"{path}: more than one world preset ({', '.join(sorted(presets))})")
    # A preset's values come first, so the file's other world options still win (as with --world).
    return _from_mapping(cls, data, str(path), _with_world(cls(), presets.pop(), f"{path}: world.preset") if presets else None)


#: The SPEC's short flags for both entry points, mapped onto the nested config fields.
ALIASES = {"--namespace": "--zenoh.namespace", "--endpoint": "--zenoh.endpoint"}


def _expand_alias(arg: str) -> str:
    name, eq, value = arg.partition("=")
    return ALIASES.get(name, name) + eq + value if arg.startswith("--") else arg


CONFIG_HELP = "--config FILE (or --config=FILE): read the options from a TOML file first; those given here override it."
WORLD_HELP = (
    "--world PRESET: the world tier ('default', 'dense', 'swarm', 'fast', 'mixed'; docs/tiers.md), applied "
    "after --config and before the other options, which still win (the same as --...world.preset PRESET)."
)
"""What --help says about --config and (where a world is built) --world, read before tyro sees the command line."""


def _take_option(argv: list[str], flag: str) -> str | None:
    """Remove ``flag VALUE`` (or ``flag=VALUE``) from ``argv`` and return VALUE; None when absent."""
    i = next((i for i, a in enumerate(argv) if a.split("=", 1)[0] == flag), None)
    if i is None:
        return None
    given = argv[i].partition("=")[2] if "=" in argv[i] else (argv[i + 1] if i + 1 < len(argv) else "")
    if not given or given.startswith("--"):
        raise ConfigError(f"{flag} needs a value")
    del argv[i : i + (1 if "=" in argv[i] else 2)]
    return given


def parse_cli(cls: type[T], argv: list[str] | None, description: str) -> T:
    """Parse ``argv`` into ``cls``: defaults, then ``--config FILE`` (TOML), then command-line overrides, then
    :func:`validate`.

    ``--namespace`` and ``--endpoint`` are accepted as short forms of ``--zenoh.namespace`` and
    ``--zenoh.endpoint``. A repeated option is refused: list-valued ones take all their values after one flag.
    """
    import tyro

    argv = [_expand_alias(a) for a in argv or []]
    flags = [a.split("=", 1)[0] for a in argv if a.startswith("--")]
    repeated = next((f for f in flags if flags.count(f) > 1), None)
    if repeated:
        raise ConfigError(f"{repeated} is given more than once (the last would silently win); give all its values after one {repeated}")
    config_file = _take_option(argv, "--config")
    default = cls() if config_file is None else load_toml(cls, config_file)
    world = _take_option(argv, "--world")
    given = [a for a in argv if a.split("=", 1)[0].endswith("world.preset")]
    if given:  # the field itself: the same as --world (tyro then sets the same name again)
        if world is not None or len(given) > 1:
            raise ConfigError("give the world preset once (--world PRESET)")
        world = _take_option(list(argv), given[0].split("=", 1)[0])
    if world is not None:
        default = _with_world(default, world)
    extra = f"{CONFIG_HELP}\n{WORLD_HELP}" if has_world(default) else CONFIG_HELP
    cfg = tyro.cli(cls, args=argv, default=default, description=f"{description.rstrip()}\n\n{extra}")
    validate(cfg)
    return cfg


def to_dict(cfg: Any) -> dict[str, Any]:
    """A plain, TOML-writable dict of a config (tuples become lists)."""

    def plain(v: Any) -> Any:
        if isinstance(v, (tuple, list)):
            return [plain(x) for x in v]
        if isinstance(v, dict):
            return {k: plain(x) for k, x in v.items()}
        return v

    return plain(dataclasses.asdict(cfg))


# -- validation: impossible values are refused when the config is read, before anything runs -------------

ONLINE_METHODS = ("haven", "haven-paper", "haven-k1", "lstm", "lstm-mpc")
"""Methods the learner trains from actors' transitions (encomp trains offline with learner.cql)."""
SUBGOAL_LEARNERS = tuple(m for m in ONLINE_METHODS if m != "lstm")
"""The trained methods that choose among HAVEN's candidates (lstm commands headings): demonstrations teach these."""
LEARNED_METHODS = (*ONLINE_METHODS, "encomp")
"""Methods that need --checkpoint for a local run."""
LSTM_METHODS = ("lstm", "lstm-mpc")
"""The methods whose network is the LSTM Q-network (ModelConfig.arch 'lstm'); the other learned ones use the DTQN."""


def _rule(test: Any, text: str) -> Any:
    """A field check: None when ``test(value)`` holds, else ``text`` (what the value must be)."""
    return lambda v: None if test(v) else text


def _at_least(lo: float) -> Any:
    return _rule(lambda v: v >= lo, f"must be >= {lo}")


_positive = _rule(lambda v: v > 0, "must be > 0")
_fraction = _rule(lambda v: 0 <= v <= 1, "must be in [0, 1]")
_below_one = _rule(lambda v: 0 <= v < 1, "must be in [0, 1)")
_up_to_one = _rule(lambda v: 0 < v <= 1, "must be in (0, 1]")


def _one_of(*choices: str) -> Any:
    return _rule(lambda v: v in choices, f"must be one of {', '.join(map(repr, choices))}")


def _span(lo: float, strict: bool = False) -> Any:
    """A (low, high) pair with lo <= low <= high (low < high for a half-open range of seeds)."""

    def check(v: tuple) -> str | None:
        ok = lo <= v[0] and (v[0] < v[1] if strict else v[0] <= v[1])
        return None if ok else f"needs {lo} <= LOW {'<' if strict else '<='} HIGH"

    return check


def _box(v: tuple) -> str | None:
    return None if v[0] < v[2] and v[1] < v[3] else "needs XMIN < XMAX and YMIN < YMAX"


def _methods() -> tuple[str, ...]:
    from common.methods import METHODS  # the registry itself, so a new method needs no change here

    return METHODS


_FIELD_RULES: dict[type, dict[str, Any]] = {
    WorldConfig: {
        "preset": _one_of(*PRESETS), "bounds": _box, "dt": _positive, "max_steps": _at_least(1), "goal_radius": _positive,
        "agent_radius": _positive, "v_max": _positive, "smoothing": _below_one,
        "n_obstacles": _span(0), "obstacle_radius": _span(0), "obstacle_vertices": _span(3), "n_enemies": _span(0),
        "fov_range": _positive, "ring_range": _at_least(0), "n_rays": _at_least(1),
    },
    CandidateConfig: {
        "generator": _one_of("cover", "paper"), "features": _one_of("detour", "exposure", "imagined", "lookahead", "paper"),
        "max_candidates": _at_least(1), "history": _at_least(1), "history_mode": _one_of("chosen", "tile"),
        "decision_steps": _at_least(1), "ring_points": _at_least(0), "ring_radius": _positive,
        "cover_angles": _at_least(1), "cover_margin": _at_least(0), "cover_range": _at_least(0),
        "max_detour": _at_least(0), "imagine_steps": _at_least(1), "imagine_draws": _at_least(1),
    },
    RewardConfig: {"gamma": _up_to_one, "shaping": _one_of("goal", "paper")},
    TrackerConfig: {
        "directions": _at_least(1), "exposure_times": _rule(lambda v: len(v) and min(v) > 0, "needs times > 0"),
        "replan_steps": _at_least(1), "contact_horizon": _positive, "response": _below_one, "safe_gap": _positive,
        "command_limit": _positive, "corner_margin": _at_least(0),
    },
    ControllerConfig: {"horizon_samples": _at_least(1), "stuck_window": _at_least(1), "escape_steps": _at_least(0)},
    ZenohConfig: {"namespace": _rule(lambda v: v.strip("/"), "must not be empty"), "mode": _one_of("peer", "client")},
    EnvConfig: {"tracker": _one_of(*TRACKERS)},
    ModelConfig: {
        "arch": _one_of("dtqn", "lstm"), "features": _one_of("detour", "exposure", "imagined", "lookahead", "paper"), "n_features": _at_least(1), "history": _at_least(1), "d_model": _at_least(1),
        "n_layers": _at_least(1), "n_heads": _at_least(1), "dim_feedforward": _at_least(1),
        "dropout": _below_one, "route_advice": _rule(lambda v: 0 <= v < math.inf, "must be finite and >= 0"),
    },
    DQNConfig: {
        "lr": _positive, "batch_size": _at_least(1), "loss": _one_of("mse", "huber"), "huber_delta": _positive,
        "target_update": _one_of("hard", "polyak"), "target_period": _at_least(1),
        "polyak_tau": _up_to_one,
    },
    ReplayConfig: {
        "capacity": _at_least(1), "alpha": _at_least(0), "beta_start": _fraction, "beta_end": _fraction,
        "beta_updates": _at_least(0), "priority_eps": _positive, "min_size": _at_least(1),
        "samples_per_insert": _positive, "spi_tolerance": _at_least(0),
    },
    DemoConfig: {
        "ratio": _below_one, "margin": _at_least(0), "weight": _at_least(0), "pretrain_updates": _at_least(0),
        "route_episodes": _at_least(0), "workers": _at_least(1),
    },
    ActorConfig: {
        "policy": lambda v: _one_of(*_methods())(v),
        "episodes": _at_least(1), "map_seed_start": _at_least(0), "episode_seed": _at_least(0), "num": _at_least(1),
        "train_map_seeds": _span(0, strict=True), "train_obstacles": _span(0), "train_enemies": _span(0),
        "epsilon_start": _fraction, "epsilon_end": _fraction, "epsilon_decay": _at_least(0),
        "epsilon_offset": _at_least(0), "publish_batch": _at_least(1), "n_step": _at_least(1), "max_buffered": _at_least(1),
        "eval_maps": _span(0, strict=True), "eval_minutes": _positive,
    },
    LearnerConfig: {
        "spawn_actors": _at_least(0), "max_minutes": _at_least(0), "max_updates": _at_least(0),
        "max_episodes": _at_least(0), "torch_threads": _at_least(1), "publish_every": _at_least(1),
        "checkpoint_minutes": _positive, "progress_seconds": _positive, "log_max_mb": _positive,
        "snapshot_every": _at_least(0),
    },
}  # fmt: skip
"""Per field: a check returning what is wrong with a value, or None."""


def flag(path: str) -> str:
    """The command-line flag of a config field's dotted path, e.g. `env.max_steps` -> `--env.max-steps`."""
    return "--" + path.replace("_", "-")


def _actor_run(cfg: ActorConfig) -> str | None:
    """`python -m actors` itself (not the actors' part of a learner config): a local run or --train."""
    if cfg.train:
        if cfg.policy not in ONLINE_METHODS:
            how = "python -m learner.cql trains it offline" if cfg.policy == "encomp" else "it does not learn"
            return f"--train: {cfg.policy} has no training actors ({how}); they train {', '.join(ONLINE_METHODS)}"
        for flag, value in (("--checkpoint", cfg.checkpoint), ("--render", cfg.render)):
            if value:
                return f"{flag} is for a local run: training actors act with the learner's weights and render nothing"
    elif cfg.evaluator:
        return "--evaluator is the learner's training evaluator: add --train"
    elif cfg.policy in LEARNED_METHODS and not cfg.checkpoint:
        trained_by = "python -m learner.cql" if cfg.policy == "encomp" else "python -m learner"
        return (f"{cfg.policy} needs --checkpoint for a local run (trained by {trained_by})"
                + ("" if cfg.policy == "encomp" else "; to run training actors instead, add --train"))  # fmt: skip
    return None


def _learner_run(cfg: LearnerConfig) -> str | None:
    policy, arch = cfg.actor.policy, cfg.model.arch
    if policy not in ONLINE_METHODS:
        return f"--actor.policy {policy}: the learner trains {', '.join(ONLINE_METHODS)} (encomp: learner.cql)"
    if cfg.model.history != cfg.actor.env.candidates.history:
        return (f"--model.history ({cfg.model.history}) must equal --actor.env.candidates.history "
                f"({cfg.actor.env.candidates.history})")  # fmt: skip
    if (policy in LSTM_METHODS) != (arch == "lstm"):
        needed = "an lstm" if policy in LSTM_METHODS else "a dtqn"
        return f"--actor.policy {policy} trains {needed} network: it needs --model.arch {needed[-4:]} (got {arch!r})"
    if arch == "dtqn" and cfg.model.d_model % cfg.model.n_heads:
        return f"--model.d-model ({cfg.model.d_model}) must be a multiple of --model.n-heads ({cfg.model.n_heads})"
    for name in ("checkpoint", "render", "evaluator"):  # python -m actors options the spawned actors cannot use
        if getattr(cfg.actor, name):
            return f"--actor.{name} is not for the learner's actors: they train with its weights (--evaluator adds the evaluator)"
    if cfg.serial and cfg.spawn_actors:
        return "--serial runs its one actor in this process: do not combine it with --spawn-actors"
    return None


_RUN_RULES: dict[type, Any] = {ActorConfig: _actor_run, LearnerConfig: _learner_run}
"""Rules of a role's whole config, applied to the top-level config only."""


def validate(cfg: Any) -> None:
    """Refuse an impossible config: ConfigError naming the option (as its flag) and the value.

    Applies every field rule to ``cfg`` and the configs nested in it, then the rule of its role (e.g. a
    learned method's local run needs --checkpoint). Configs of other modules are walked into as well.
    """

    def walk(node: Any, prefix: str) -> None:
        rules = _FIELD_RULES.get(type(node), {})
        for field in dataclasses.fields(node):
            value = getattr(node, field.name)
            if dataclasses.is_dataclass(value):
                walk(value, f"{prefix}{field.name}.")
            elif field.name in rules and (problem := rules[field.name](value)):
                raise ConfigError(f"{flag(prefix + field.name)} {problem}, got {value!r}")

    walk(cfg, "")
    problem = _RUN_RULES[type(cfg)](cfg) if type(cfg) in _RUN_RULES else None
    if problem:
        raise ConfigError(problem)
