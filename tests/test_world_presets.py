"""World tiers (common/world_presets.py): each preset builds real worlds with its SPEC section 1 values, the
'mixed' preset gives every map its tier by seed, and --world / the preset field / TOML all select them with
the other options still winning."""

from __future__ import annotations

import dataclasses
import json
import math
from pathlib import Path

import numpy as np
import pytest

from actors.env import HavenNavEnv
from actors.evaluate.config import EvalConfig
from actors.evaluate.protocol import main as eval_main
from actors.world import World, generate_map
from common.config import ActorConfig, ConfigError, EnvConfig, LearnerConfig, WorldConfig, load_toml, parse_cli, with_world
from common.world_presets import MIXED_TIERS, PRESETS, TIERS, preset_world, world_for_map

DEFAULT = WorldConfig()


def train_counts(tier: str) -> tuple[tuple[int, int], tuple[int, int]]:
    """What --world gives a training actor's counts."""
    actor = with_world(ActorConfig(), tier)
    return actor.train_obstacles, actor.train_enemies


def enemy_steps(world: World) -> np.ndarray:
    """Per enemy, the distance it moved in one world step."""
    before = world.enemy_pos.copy()
    world.step(np.zeros(2))
    return np.hypot(*(world.enemy_pos - before).T)


@pytest.mark.parametrize("tier", [t for t in TIERS if t != "default"])
def test_a_tier_changes_only_its_own_fields_and_its_worlds_follow_them(tier: str) -> None:
    world_cfg = preset_world(DEFAULT, tier)
    changed = {f.name for f in dataclasses.fields(WorldConfig) if getattr(world_cfg, f.name) != getattr(DEFAULT, f.name)}
    assert changed == {"preset", *TIERS[tier]}
    for map_seed in range(3):
        world = World(world_cfg, map_seed, 0)
        assert len(world.map.obstacles) == world_cfg.n_obstacles[0]
        assert len(world.enemy_pos) == world_cfg.n_enemies[0]
        assert np.allclose(world.enemy_aperture, math.radians(world_cfg.fov_aperture_deg), atol=world_cfg.fov_aperture_jitter)
        # Enemies keep their speed except when a wall bounces them.
        assert np.median(enemy_steps(world)) == pytest.approx(world_cfg.enemy_speed * world_cfg.dt, rel=1e-6)


def test_the_default_preset_is_the_default_world_and_maps_are_unchanged() -> None:
    assert preset_world(DEFAULT, "default") == DEFAULT
    assert preset_world(preset_world(DEFAULT, "fast"), "default") == DEFAULT  # presets are absolute
    for seed in range(5):
        a, b = generate_map(DEFAULT, seed), generate_map(preset_world(DEFAULT, "fast"), seed)
        assert all(np.array_equal(p, q) for p, q in zip(a.obstacles, b.obstacles, strict=True))


def test_training_widens_each_tier_as_it_widens_the_default() -> None:
    spec = ActorConfig()
    assert train_counts("default") == (spec.train_obstacles, spec.train_enemies)
    for tier in PRESETS:
        world = preset_world(DEFAULT, tier)
        (o_lo, o_hi), (e_lo, e_hi) = train_counts(tier)
        assert o_lo <= world.n_obstacles[0] <= o_hi and e_lo <= world.n_enemies[0] <= e_hi
        assert (o_hi - o_lo, e_hi - e_lo) == (6, 4)


def test_mixed_gives_each_map_its_tier_by_seed_and_moves_training_counts_with_it() -> None:
    mixed = preset_world(DEFAULT, "mixed")
    for map_seed in range(8):
        tier = MIXED_TIERS[map_seed % 4]
        assert world_for_map(mixed, map_seed) == preset_world(DEFAULT, tier)
        world = World(mixed, map_seed, 1)
        assert world.cfg.preset == tier and len(world.enemy_pos) == world.cfg.n_enemies[0]
    training = dataclasses.replace(mixed, n_obstacles=(4, 10), n_enemies=(3, 7))
    dense = world_for_map(training, MIXED_TIERS.index("dense"))
    assert (dense.n_obstacles, dense.n_enemies) == train_counts("dense")
    # The env builds the tier's world too (its per-map config is what every method reads).
    env = HavenNavEnv(EnvConfig(world=mixed))
    env.reset(options={"map_seed": MIXED_TIERS.index("fast"), "episode_seed": 0})
    assert env.world.cfg.enemy_speed == TIERS["fast"]["enemy_speed"]


def test_world_flag_sets_the_tier_everywhere_and_later_options_win() -> None:
    learner = parse_cli(LearnerConfig, ["--world", "dense"], "")
    assert learner.actor.env.world == preset_world(DEFAULT, "dense")
    assert (learner.actor.train_obstacles, learner.actor.train_enemies) == train_counts("dense")
    explicit = parse_cli(LearnerConfig, ["--world", "swarm", "--actor.env.world.n-enemies", "8", "8", "--actor.train-enemies", "6", "9"], "")
    assert explicit.actor.env.world.n_enemies == (8, 8) and explicit.actor.train_enemies == (6, 9)
    assert explicit.actor.env.world.preset == "swarm"
    assert parse_cli(EvalConfig, ["--env.world.preset", "fast"], "").env.world == preset_world(DEFAULT, "fast")
    assert parse_cli(EvalConfig, ["--world=fast"], "").env.world == preset_world(DEFAULT, "fast")


@pytest.mark.parametrize(
    "argv, says",
    [
        (["--world", "crowded"], "--world must be one of"),
        (["--world"], "--world needs a value"),
        (["--world", "dense", "--env.world.preset", "fast"], "once"),
    ],
)
def test_bad_world_flags_are_refused_with_the_known_presets(argv: list[str], says: str) -> None:
    with pytest.raises(ConfigError, match=says):
        parse_cli(EvalConfig, argv, "")


def test_a_toml_preset_applies_first_and_the_files_other_values_win(tmp_path: Path) -> None:
    path = tmp_path / "dense.toml"
    path.write_text('[actor.env.world]\npreset = "dense"\nobstacle_radius = [0.5, 1.5]\n')
    cfg = load_toml(LearnerConfig, path)
    assert cfg.actor.env.world == dataclasses.replace(preset_world(DEFAULT, "dense"), obstacle_radius=(0.5, 1.5))
    assert cfg.actor.train_obstacles == train_counts("dense")[0]
    path.write_text('[actor.env.world]\npreset = "arena"\n')
    with pytest.raises(ConfigError, match="preset"):
        parse_cli(LearnerConfig, ["--config", str(path)], "")


def test_help_explains_the_world_flag(capsys) -> None:
    with pytest.raises(SystemExit):
        parse_cli(EvalConfig, ["--help"], "")
    assert "--world PRESET" in capsys.readouterr().out


def test_an_evaluation_records_its_tier_and_leaves_the_paper_out(tmp_path: Path) -> None:
    out = tmp_path / "swarm"
    argv = ["--world", "swarm", "--methods", "goal", "--maps", "0", "1", "--episodes", "1", "--workers", "1",
            "--out", str(out), "--gallery-maps"]  # fmt: skip
    assert eval_main(argv) == 0
    summary = (out / "summary.md").read_text()
    assert "World: `swarm`" in summary and "Beside the paper" not in summary
    assert json.loads((out / "run-eval.json").read_text())["config"]["env"]["world"]["preset"] == "swarm"
