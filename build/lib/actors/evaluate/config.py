"""The evaluation's configuration: :class:`EvalConfig` (the command line of ``python -m actors.evaluate``),
the full and reduced protocols, and their validation."""

from __future__ import annotations

import dataclasses

from common.config import ConfigError, EnvConfig

ORACLE = "oracle"
"""The reference method whose exposure every method's regret is measured against."""
FULL_MAPS = (0, 100)
FULL_EPISODES = 50
REDUCED_MAPS = (0, 10)
REDUCED_EPISODES = 5


@dataclasses.dataclass
class EvalConfig:
    """`python -m actors.evaluate`: run the SPEC section 5 protocol for several methods and summarize it."""

    methods: tuple[str, ...] = ()
    """Methods to evaluate (registry names, see actors/policies), each also as LABEL=METHOD to run it under
    another name (e.g. haven-mixed=haven with --checkpoint haven-mixed=FILE beside haven); empty = every
    registered method that builds without options (plus those given a --checkpoint)."""
    maps: tuple[int, int] = FULL_MAPS
    """Map seeds [start, stop): 0..99 are the evaluation maps, disjoint from every training seed."""
    episodes: int = FULL_EPISODES
    """Episodes per map; episode j uses seed episode_seed_base + j (enemy spawns and motion)."""
    episode_seed_base: int = 0
    """Seed of each map's first episode."""
    reduced: bool = False
    """Quick protocol for checks and CI: maps 0..9 x 5 episodes (replaces --maps and --episodes)."""
    workers: int = 2
    """Worker processes (spawned); 1 runs in this process."""
    out: str = "runs/eval"
    """Output directory: per-episode CSVs (the resume state), summary.{csv,md,tex}, plots, gallery/."""
    checkpoint: tuple[str, ...] = ()
    """Per-method checkpoints as METHOD=PATH, e.g. haven=runs/a/checkpoint.pt."""
    option: tuple[str, ...] = ()
    """Per-method constructor options as METHOD.KEY=VALUE (VALUE a Python literal, else a string)."""
    gallery_maps: tuple[int, ...] = (0, 1, 2)
    """Maps rendered once per method (episode seed episode_seed_base) into OUT/gallery/; empty = none."""
    gallery_video: bool = False
    """Also animate each gallery episode as OUT/gallery/<method>-map<m>.gif (about 20 s of CPU each)."""
    bootstrap_resamples: int = 2000
    """Bootstrap resamples (the non-rate metrics' intervals and the rates' map-resampling ones)."""
    bootstrap_seed: int = 0
    """Seed of the bootstrap, so a table regenerates exactly."""
    confidence: float = 0.95
    """Confidence level of every interval."""
    reference: str = "docs/results/table1.csv"
    """The paper's numbers (a copy of the SPEC's reference/table1.csv); a relative path is looked up in the
    working directory, then in the repository root."""
    progress: bool = True
    """Show a progress bar (episodes/s, ETA) on stderr."""
    env: EnvConfig = dataclasses.field(default_factory=EnvConfig)
    """The environment every method runs in (evaluation defaults: 6 obstacles, 5 enemies)."""

    def map_seeds(self) -> range:
        return range(*(REDUCED_MAPS if self.reduced else self.maps))

    def episode_seeds(self) -> range:
        n = REDUCED_EPISODES if self.reduced else self.episodes
        return range(self.episode_seed_base, self.episode_seed_base + n)


def validate(cfg: EvalConfig) -> None:
    """Reject impossible protocols with a clear message."""
    if cfg.reduced and (tuple(cfg.maps) != FULL_MAPS or cfg.episodes != FULL_EPISODES):
        raise ConfigError("--reduced sets the maps (0..9) and episodes (5) itself; do not combine it with --maps/--episodes")
    start, stop = cfg.maps
    if not 0 <= start < stop:
        raise ConfigError(f"--maps needs 0 <= START < STOP, got {cfg.maps}")
    if cfg.episodes < 1 or cfg.episode_seed_base < 0:
        raise ConfigError("--episodes must be >= 1 and --episode-seed-base >= 0")
    if cfg.workers < 1:
        raise ConfigError(f"--workers must be >= 1, got {cfg.workers}")
    if cfg.bootstrap_resamples < 1:
        raise ConfigError(f"--bootstrap-resamples must be >= 1, got {cfg.bootstrap_resamples}")
    if not 0 < cfg.confidence < 1:
        raise ConfigError(f"--confidence must be in (0, 1), got {cfg.confidence}")
    if any(m < 0 for m in cfg.gallery_maps):
        raise ConfigError(f"--gallery-maps must be seeds >= 0, got {cfg.gallery_maps}")
