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

T = TypeVar("T")


class ConfigError(ValueError):
    """A config file or override that does not fit its dataclass."""


@dataclasses.dataclass
class WorldConfig:
    """The 2D world: bounds, agent, obstacles, enemies and their sensing (SPEC section 1)."""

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

    max_candidates: int = 9
    """C: candidates per decision, padded with a validity mask."""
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
    decision_steps: int = 20
    """H: the high level re-decides after at most this many low-level steps."""


@dataclasses.dataclass
class RewardConfig:
    """Per-low-level-step reward terms (SPEC section 3, defaults from the authors' code)."""

    w_progress: float = 1.0
    """Weight of subgoal progress d_{t-1}^sub - d_t^sub (per m)."""
    w_goal_progress: float = 0.5
    """Weight of goal progress (per m)."""
    w_exposed: float = 2.0
    """Penalty per step in which the agent is seen."""
    w_collision: float = 5.0
    """Penalty per step in contact."""
    w_time: float = 0.1
    """Penalty per step."""
    b_subgoal: float = 3.0
    """Bonus on reaching the subgoal."""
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
    n_features: int = 16
    """Per-candidate feature size (the SPEC's 16-D schema)."""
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


@dataclasses.dataclass
class ActorConfig:
    """`python -m actors`: a learned policy without --checkpoint trains (N actors connect to the learner);
    anything else runs --episodes locally on evaluation maps and prints the metrics."""

    policy: str = "haven"
    """Method: haven, haven-k1, lstm, lstm-mpc, encomp, pf-fov, vfh, dwa, greedy, mppi (see actors/policies).
    Training actors build the env this method trains in (actors.heading_env.make_env)."""
    checkpoint: str = ""
    """Trained weights (a learner checkpoint or weights file) for a learned policy; empty = train."""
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
    """Stop cleanly (checkpoint written, log finalized) after this many minutes; 0 = no limit."""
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
    actor: ActorConfig = dataclasses.field(default_factory=ActorConfig)
    """Actors spawned by --spawn-actors or --serial, and the env used for evaluation."""
    zenoh: ZenohConfig = dataclasses.field(default_factory=ZenohConfig)
    """Zenoh session (the learner listens on zenoh.endpoint)."""


def _from_mapping(cls: type[T], data: dict[str, Any], where: str) -> T:
    """Build a dataclass from a (nested) TOML mapping, rejecting unknown keys with a clear message."""
    if not isinstance(data, dict):
        raise ConfigError(f"{where}: expected a table, got {type(data).__name__}")
    hints = typing.get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls)}
    kwargs: dict[str, Any] = {}
    for key, value in data.items():
        name = key.replace("-", "_")
        if name not in fields:
            raise ConfigError(f"{where}: unknown option {key!r}; known: {', '.join(sorted(fields))}")
        tp = hints[name]
        if dataclasses.is_dataclass(tp):
            kwargs[name] = _from_mapping(tp, value, f"{where}.{key}")
        else:
            kwargs[name] = _coerce(value, tp, f"{where}.{key}")
    return cls(**kwargs)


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
    return _from_mapping(cls, data, str(path))


#: The SPEC's short flags for both entry points, mapped onto the nested config fields.
ALIASES = {"--namespace": "--zenoh.namespace", "--endpoint": "--zenoh.endpoint"}


def _expand_alias(arg: str) -> str:
    name, eq, value = arg.partition("=")
    return ALIASES.get(name, name) + eq + value if arg.startswith("--") else arg


def parse_cli(cls: type[T], argv: list[str] | None, description: str) -> T:
    """Parse ``argv`` into ``cls``: defaults, then ``--config FILE`` (TOML), then command-line overrides.

    ``--namespace`` and ``--endpoint`` are accepted as short forms of ``--zenoh.namespace`` and
    ``--zenoh.endpoint``. A repeated option is refused: list-valued ones take all their values after one flag.
    """
    import tyro

    argv = [_expand_alias(a) for a in argv or []]
    default = cls()
    if "--config" in argv:
        i = argv.index("--config")
        if i + 1 >= len(argv):
            raise ConfigError("--config needs a file")
        default = load_toml(cls, argv[i + 1])
        del argv[i : i + 2]
    flags = [a.split("=", 1)[0] for a in argv if a.startswith("--")]
    repeated = next((f for f in flags if flags.count(f) > 1), None)
    if repeated:
        raise ConfigError(f"{repeated} is given more than once (the last would silently win); give all its values after one {repeated}")
    return tyro.cli(cls, args=argv, default=default, description=description)


def to_dict(cfg: Any) -> dict[str, Any]:
    """A plain, TOML-writable dict of a config (tuples become lists)."""

    def plain(v: Any) -> Any:
        if isinstance(v, (tuple, list)):
            return [plain(x) for x in v]
        if isinstance(v, dict):
            return {k: plain(x) for k, x in v.items()}
        return v

    return plain(dataclasses.asdict(cfg))
