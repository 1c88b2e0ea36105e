"""actors/render.py: pictures and animations of episodes, written to real files and read back."""

from __future__ import annotations

import matplotlib.pyplot as plt
import numpy as np
import torch
from PIL import Image, ImageSequence

from actors.__main__ import main as actors_main
from actors.policies.haven import HavenPolicy
from actors.render import draw, render_gif
from actors.rollout import run_episode
from actors.world import World
from common.config import EnvConfig, ModelConfig, WorldConfig
from common.model import DTQN



def frames(path) -> list[np.ndarray]:
    with Image.open(path) as gif:
        assert gif.format == "GIF"
        return [np.asarray(frame.convert("RGB")) for frame in ImageSequence.Iterator(gif)]


def gold_pixels(rgb: np.ndarray) -> int:
    """Pixels of the chosen subgoals' gold stars (as antialiased and quantized into the GIF) inside the map,
    left of the legend."""
    r, g, b = np.moveaxis(rgb[:, : int(rgb.shape[1] * 0.75)].astype(int), -1, 0)
    return int(np.sum((r > 180) & (g > 140) & (g < 230) & (b < 90)))


def test_the_cli_animates_the_first_episode(tmp_path, capsys):
    out = tmp_path / "gifs" / "pf-fov.gif"
    argv = ["--policy", "pf-fov", "--episodes", "1", "--render-video", str(out), "--env.world.max-steps", "12"]
    assert actors_main(argv) == 0
    assert f"animated the first episode to {out}" in capsys.readouterr().out
    got = frames(out)
    assert len(got) == 13  # the start and each of the 12 steps
    assert not np.array_equal(got[0], got[-1])  # things move


def test_a_subgoal_method_is_animated_with_its_candidates_and_choices(tmp_path):
    torch.manual_seed(0)
    policy = HavenPolicy(model=DTQN(ModelConfig()))
    env = EnvConfig(world=WorldConfig(max_steps=16))
    run_episode(policy, True, env, 2, 0, video=tmp_path / "haven.gif")
    got = frames(tmp_path / "haven.gif")
    assert len(got) == 17
    assert all(gold_pixels(frame) > 20 for frame in got)  # the subgoal chosen at t = 0 is drawn from the start


def test_long_episodes_keep_a_bounded_number_of_frames_first_and_last_included(tmp_path):
    world = World(WorldConfig(max_steps=12), 1, 0)
    while not world.done:
        world.step(np.array([1.0, 1.0]))
    render_gif(world, tmp_path / "short.gif", max_frames=4)
    got = frames(tmp_path / "short.gif")
    assert len(got) == 4
    render_gif(world, tmp_path / "full.gif")
    full = frames(tmp_path / "full.gif")
    assert np.array_equal(got[0], full[0]) and np.array_equal(got[-1], full[-1])


def test_the_picture_shows_every_enemy_track_over_the_whole_episode():
    world = World(WorldConfig(max_steps=25), 3, 0)
    while not world.done:
        world.step(np.zeros(2))
    fig, ax = plt.subplots()
    try:
        draw(ax, world)
        (tracks,) = [c for c in ax.collections if c.get_gid() == "enemy-tracks"]
        segments = tracks.get_segments()
        assert len(segments) == len(world.enemy_pos) and all(len(seg) == world.t + 1 for seg in segments)
        np.testing.assert_allclose([seg[0] for seg in segments], world.enemy_trace[0][0])
        np.testing.assert_allclose([seg[-1] for seg in segments], world.enemy_pos)
    finally:
        plt.close(fig)
