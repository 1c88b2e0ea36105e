"""The evaluation protocol: statistics against independent computations, resume, torn files, outputs, errors.

Real worlds and real policies on a tiny protocol (pf-fov, 2 maps x 2 episodes); the full protocol never runs here.
"""

from __future__ import annotations

import csv
import dataclasses
import fcntl
import math
import os
from pathlib import Path

import numpy as np
import pytest
import torch

from actors.evaluate import (
    EvalConfig,
    cluster_bootstrap_interval,
    evaluate,
    load_reference,
    load_rows,
    main,
    summarize,
    wilson_interval,
)
from common.checkpoint import save_checkpoint
from common.config import ConfigError, EnvConfig, ModelConfig
from common.model import DTQN, model_to_dict
from common.pipeline import pipeline_record

Z95 = 1.959963984540054


def tiny(out: Path, **kw) -> EvalConfig:
    base = dict(methods=("pf-fov",), maps=(0, 2), episodes=2, workers=1, out=str(out), gallery_maps=(0,), progress=False)
    base.update(kw)
    return EvalConfig(**base)


def read_csv(path: Path) -> list[dict[str, str]]:
    with path.open(newline="") as f:
        return list(csv.DictReader(f))


def row(map_seed: int, episode_seed: int, success: float, path_length: float, exposure: float, **extra) -> dict:
    base = dict(
        method="pf-fov", map_seed=map_seed, episode_seed=episode_seed, success=success, collision=0.0,
        collision_steps=0.0, path_length=path_length, time_to_goal=40.0 + path_length if success else math.nan,
        exposure=exposure, exposure_fraction=exposure / 50.0, min_clearance=0.5, steps=200.0, wall_s=0.1, cpu_s=0.05,
    )
    base.update(extra)
    return base


# -- statistics -----------------------------------------------------------------------------------------


def closed_form_wilson(k: int, n: int, z: float = Z95) -> tuple[float, float]:
    p = k / n
    centre = (2 * n * p + z**2) / (2 * (n + z**2))
    half = z * math.sqrt(z**2 + 4 * n * p * (1 - p)) / (2 * (n + z**2))
    return centre - half, centre + half


@pytest.mark.parametrize("k,n", [(0, 10), (8, 10), (5, 5), (37, 50), (1, 4999)])
def test_wilson_matches_the_closed_form(k: int, n: int) -> None:
    lo, hi = wilson_interval(k, n)
    want = closed_form_wilson(k, n)
    assert lo == pytest.approx(max(0.0, want[0]), abs=1e-12)
    assert hi == pytest.approx(min(1.0, want[1]), abs=1e-12)


def test_wilson_textbook_values_and_empty() -> None:
    # Newcombe (1998), Table I: 81/263 -> 0.2553 to 0.3662; 15/148 -> 0.0624 to 0.1605.
    assert wilson_interval(81, 263) == pytest.approx((0.2553, 0.3662), abs=1e-4)
    assert wilson_interval(15, 148) == pytest.approx((0.0624, 0.1605), abs=1e-4)
    assert all(math.isnan(v) for v in wilson_interval(0, 0))


def loop_cluster_bootstrap(values, maps, resamples, seed, confidence=0.95):
    """An independent, plain-loop computation of the documented map-resampling bootstrap."""
    ids = sorted(set(maps))
    by_map = {m: [v for v, mm in zip(values, maps, strict=True) if mm == m and math.isfinite(v)] for m in ids}
    draws = np.random.default_rng(seed).integers(0, len(ids), (resamples, len(ids)))
    means = []
    for draw in draws:
        pooled = [v for i in draw for v in by_map[ids[i]]]
        if pooled:
            means.append(sum(pooled) / len(pooled))
    return tuple(np.quantile(means, [(1 - confidence) / 2, (1 + confidence) / 2]))


def test_cluster_bootstrap_matches_a_plain_loop() -> None:
    rng = np.random.default_rng(7)
    maps = np.repeat(np.arange(6), [3, 5, 2, 4, 4, 1])
    values = rng.normal(10, 3, len(maps)) + maps  # map effects, as in the real protocol
    values[[2, 9]] = np.nan  # e.g. time to goal of failed episodes
    got = cluster_bootstrap_interval(values, maps, 500, seed=3)
    assert got == pytest.approx(loop_cluster_bootstrap(values.tolist(), maps.tolist(), 500, 3), abs=1e-12)
    mean = np.nanmean(values)
    assert got[0] < mean < got[1]


def test_cluster_bootstrap_degenerate_cases() -> None:
    # Every map has the same mean: no map-to-map variance, a zero-width interval.
    assert cluster_bootstrap_interval(np.array([1.0, 3.0, 2.0, 2.0]), np.array([0, 0, 1, 1]), 200, 0) == (2.0, 2.0)
    assert all(math.isnan(v) for v in cluster_bootstrap_interval(np.array([math.nan, math.nan]), np.array([0, 1]), 50, 0))
    # One map: the episodes are resampled instead, so the interval is not zero-width.
    lo, hi = cluster_bootstrap_interval(np.array([1.0, 2.0, 3.0, 4.0]), np.zeros(4), 500, 0)
    assert 1.0 <= lo < 2.5 < hi <= 4.0


def test_summarize_hand_made_rows() -> None:
    rows = [
        row(0, 0, 1.0, 30.0, 0.0),
        row(0, 1, 0.0, 80.0, 10.0, collision=1.0),
        row(1, 0, 1.0, 34.0, 2.0),
        row(1, 1, 1.0, 36.0, 4.0),
        row(2, 0, 0.0, 90.0, 20.0),
    ]
    s = summarize("pf-fov", rows, resamples=400, seed=5)
    assert (s.episodes, s.maps) == (5, 3)
    m = s.metrics
    assert m["success"].mean == pytest.approx(0.6)
    assert (m["success"].lo, m["success"].hi) == pytest.approx(closed_form_wilson(3, 5), abs=1e-12)
    assert (m["collision"].lo, m["collision"].hi) == pytest.approx(closed_form_wilson(1, 5), abs=1e-12)
    assert m["path_length"].mean == pytest.approx(54.0)
    # Time to goal only over the 3 successes: 70, 74, 76.
    assert (m["time_to_goal"].mean, m["time_to_goal"].n) == (pytest.approx(220 / 3), 3)
    assert m["exposure"].mean == pytest.approx(7.2)
    assert m["exposure_fraction"].mean == pytest.approx(7.2 / 50)
    maps = [r["map_seed"] for r in rows]
    for key in ("path_length", "time_to_goal", "exposure"):
        want = loop_cluster_bootstrap([r[key] for r in rows], maps, 400, 5)
        assert (m[key].lo, m[key].hi) == pytest.approx(want, abs=1e-12)
    want = loop_cluster_bootstrap([r["success"] for r in rows], maps, 400, 5)
    assert (m["success"].cluster_lo, m["success"].cluster_hi) == pytest.approx(want, abs=1e-12)
    assert s.episodes_per_s == pytest.approx(10.0) and s.episodes_per_cpu_s == pytest.approx(20.0)


def test_time_to_goal_is_nan_without_successes() -> None:
    s = summarize("pf-fov", [row(0, 0, 0.0, 50.0, 1.0), row(1, 0, 0.0, 60.0, 1.0)], resamples=50)
    t = s.metrics["time_to_goal"]
    assert t.n == 0 and all(math.isnan(v) for v in (t.mean, t.lo, t.hi))
    assert s.metrics["success"].mean == 0.0


def test_reference_maps_our_names_to_the_papers_rows() -> None:
    ref = load_reference("docs/results/table1.csv")
    assert ref["pf-fov"]["paper Table I"]["success"] == pytest.approx(0.49)
    assert ref["haven"]["paper Table I"]["path_length"] == pytest.approx(70.7)
    assert ref["vfh"]["authors' code on seeds 0-99"]["collision"] == pytest.approx(0.53)
    assert "mppi" not in ref
    assert load_reference("no/such/table.csv") == {}


# -- the results files ----------------------------------------------------------------------------------


def test_load_rows_drops_torn_malformed_and_duplicate_lines(tmp_path: Path) -> None:
    path = tmp_path / "episodes-pf-fov.csv"
    header = (
        "method,map_seed,episode_seed,success,collision,collision_steps,path_length,time_to_goal,exposure,"
        "exposure_fraction,min_clearance,steps,wall_s\n"
    )
    good = ["pf-fov,0,0,1.0,0.0,0.0,30.5,33.0,1.0,0.03,0.2,132.0,0.05\n", "pf-fov,0,1,0.0,1.0,3.0,90.0,nan,5.0,0.02,0.0,1000.0,0.3\n"]
    path.write_text(header + good[0] + "pf-fov,0,0,1.0,0.0,0.0,31.0,33.0,1.0,0.03,0.2,132.0,0.05\n"  # duplicate unit
                    + "pf-fov,1,x,1.0\n" + "vfh,1,0,1.0,0.0,0.0,30.5,33.0,1.0,0.03,0.2,132.0,0.05\n"  # malformed
                    + good[1] + "pf-fov,1,1,1.0,0.0,0.0,3")  # torn by a crash
    loaded = load_rows(path, "pf-fov")
    assert (loaded.torn, loaded.malformed, loaded.duplicates) == (1, 2, 1)
    assert [(r["map_seed"], r["episode_seed"]) for r in loaded.rows] == [(0, 0), (0, 1)]
    assert loaded.rows[0]["path_length"] == 30.5 and math.isnan(loaded.rows[1]["time_to_goal"])
    assert path.read_text() == header + "".join(good)  # rewritten clean, so appends start on a fresh line
    again = load_rows(path, "pf-fov")
    assert (again.torn, again.malformed, again.duplicates, len(again.rows)) == (0, 0, 0, 2)


# -- whole runs -----------------------------------------------------------------------------------------


def test_run_writes_everything_and_a_rerun_skips_completed_units(tmp_path: Path) -> None:
    out = tmp_path / "eval"
    first = evaluate(tiny(out))
    assert first.ran == {"pf-fov": 4} and first.skipped == {"pf-fov": 0} and first.failed == {"pf-fov": 0}
    for name in ("summary.csv", "summary.md", "summary.tex", "bars.png", "scatter.png", "gallery/pf-fov-map0.png", "methods.json"):
        assert (out / name).stat().st_size > 0, name
    assert (out / "bars.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    rows = read_csv(out / "episodes-pf-fov.csv")
    assert sorted((int(r["map_seed"]), int(r["episode_seed"])) for r in rows) == [(0, 0), (0, 1), (1, 0), (1, 1)]
    summary = read_csv(out / "summary.csv")
    assert summary[0]["method"] == "pf-fov" and int(summary[0]["episodes"]) == 4
    assert float(summary[0]["success_mean"]) == pytest.approx(np.mean([float(r["success"]) for r in rows]))
    md = (out / "summary.md").read_text()
    assert "| pf-fov | 4 |" in md and "Potential Fields + Predicted FoV Unions | paper Table I | 0.490" in md
    assert "\\begin{tabular}" in (out / "summary.tex").read_text()

    second = evaluate(tiny(out))
    assert second.ran == {"pf-fov": 0} and second.skipped == {"pf-fov": 4}
    assert len(read_csv(out / "episodes-pf-fov.csv")) == 4

    # A crash: the last finished row lost, the one being written torn. The rerun redoes exactly that unit.
    lines = (out / "episodes-pf-fov.csv").read_text().splitlines(keepends=True)
    (out / "episodes-pf-fov.csv").write_text("".join(lines[:-1]) + lines[-1][:17])
    third = evaluate(tiny(out))
    assert third.ran == {"pf-fov": 1} and third.skipped == {"pf-fov": 3} and third.dropped["pf-fov"].torn == 1
    after = read_csv(out / "episodes-pf-fov.csv")
    assert len(after) == 4 and len({(r["map_seed"], r["episode_seed"]) for r in after}) == 4
    metric_keys = ("success", "path_length", "exposure", "min_clearance", "steps")
    assert {(r["map_seed"], r["episode_seed"]): [r[k] for k in metric_keys] for r in after} == {
        (r["map_seed"], r["episode_seed"]): [r[k] for k in metric_keys] for r in rows
    }

    # A larger protocol in the same directory reuses the 4 units and runs only the new ones.
    bigger = evaluate(tiny(out, maps=(0, 3)))
    assert bigger.ran == {"pf-fov": 2} and bigger.skipped == {"pf-fov": 4}


def test_the_oracle_is_labelled_under_any_name_and_every_row_gets_its_regret(tmp_path: Path) -> None:
    out = tmp_path / "eval"
    cfg = tiny(out, methods=("goal", "oracle", "short=oracle"), maps=(0, 1), episodes=1, gallery_maps=(),
               option=("oracle.lookahead=4", "short.lookahead=2"))  # fmt: skip
    evaluate(cfg)
    md = (out / "summary.md").read_text()
    assert "| oracle (uses the simulator, not deployable) | 1 |" in md
    assert "| short (uses the simulator, not deployable) | 1 |" in md  # an alias of the oracle is no method either
    assert "| goal | 1 |" in md
    exposure = {m: float(read_csv(out / f"episodes-{m}.csv")[0]["exposure"]) for m in ("goal", "oracle", "short")}
    regrets = md.split("## Regret to the oracle")[1]
    for method in ("goal", "short"):
        assert f"| {method} | 1 | {exposure[method] - exposure['oracle']:.2f} [" in regrets
    assert "| oracle | 1 |" not in regrets


def test_two_spawned_workers_give_the_same_episodes(tmp_path: Path) -> None:
    serial = evaluate(tiny(tmp_path / "serial", methods=("pf-fov", "greedy"), gallery_maps=()))
    parallel = evaluate(tiny(tmp_path / "parallel", methods=("pf-fov", "greedy"), workers=2, gallery_maps=()))
    assert serial.ran == parallel.ran == {"pf-fov": 4, "greedy": 4}

    def metrics(out: Path, method: str) -> dict:
        timing = ("wall_s", "cpu_s", "load1")
        rows = read_csv(out / f"episodes-{method}.csv")
        return {(r["map_seed"], r["episode_seed"]): {k: v for k, v in r.items() if k not in timing} for r in rows}

    for method in ("pf-fov", "greedy"):
        assert metrics(tmp_path / "serial", method) == metrics(tmp_path / "parallel", method)


def test_a_changed_configuration_is_not_mixed_into_old_results(tmp_path: Path) -> None:
    evaluate(tiny(tmp_path, maps=(0, 1), episodes=1, gallery_maps=()))
    cfg = tiny(tmp_path, maps=(0, 1), episodes=1, gallery_maps=())
    cfg.env.world = dataclasses.replace(cfg.env.world, n_enemies=(3, 3))
    with pytest.raises(ConfigError, match="another configuration"):
        evaluate(cfg)


def test_the_hiding_trackers_settings_count_only_where_it_drives(tmp_path: Path) -> None:
    def run(tracker: str, w_exposure: float):
        env = EnvConfig(tracker=tracker)
        env.hiding = dataclasses.replace(env.hiding, w_exposure=w_exposure)
        return evaluate(tiny(tmp_path / tracker, methods=("goal",), maps=(0, 1), episodes=1, gallery_maps=(), env=env))

    assert run("pf", 24.0).ran == {"goal": 1}
    assert run("pf", 12.0).skipped == {"goal": 1}, "the potential field does not read env.hiding"
    assert run("hiding", 24.0).ran == {"goal": 1}
    with pytest.raises(ConfigError, match="another configuration of goal .*w_exposure"):
        run("hiding", 12.0)


def test_the_features_heading_hypotheses_count_only_where_the_features_predict_exposure(tmp_path: Path) -> None:
    def run(features: str, spread: tuple[float, ...]):
        env = EnvConfig()
        env.candidates = dataclasses.replace(env.candidates, features=features, feature_heading_spread=spread)
        return evaluate(tiny(tmp_path / features, methods=("goal",), maps=(0, 1), episodes=1, gallery_maps=(), env=env))

    assert run("paper", ()).ran == {"goal": 1}
    assert run("paper", (-1.0, 0.0, 1.0)).skipped == {"goal": 1}, "the paper's features predict nothing"
    assert run("exposure", ()).ran == {"goal": 1}
    with pytest.raises(ConfigError, match="another configuration of goal .*feature_heading_spread"):
        run("exposure", (-1.0, 0.0, 1.0))


def test_failing_episodes_are_logged_counted_and_not_written(tmp_path: Path) -> None:
    # A constructor option the policy accepts but cannot use: every episode raises inside the policy.
    report = evaluate(tiny(tmp_path, maps=(0, 1), episodes=2, gallery_maps=(), option=("pf-fov.cfg=3",)))
    assert report.failed == {"pf-fov": 2} and report.ran == {"pf-fov": 0}
    assert "Traceback" in (tmp_path / "errors-pf-fov.log").read_text()
    assert not (tmp_path / "episodes-pf-fov.csv").exists()
    assert any("only 0 of 2 episodes" in n for n in report.notes)


def test_learned_method_with_a_checkpoint_and_its_history(tmp_path: Path) -> None:
    torch.manual_seed(0)
    model = DTQN(ModelConfig(history=1))  # the memory-less ablation: the env must build k = 1 histories
    ckpt = tmp_path / "checkpoint.pt"
    save_checkpoint(ckpt, {"dqn": {"model": model_to_dict(model.cfg), "online": model.state_dict()}, "pipeline": pipeline_record(EnvConfig())})
    report = evaluate(tiny(tmp_path / "eval", methods=("haven",), maps=(0, 1), episodes=1, gallery_maps=(), checkpoint=(f"haven={ckpt}",)))
    assert report.ran == {"haven": 1} and report.failed == {"haven": 0}
    rows = read_csv(tmp_path / "eval" / "episodes-haven.csv")
    assert float(rows[0]["decisions"]) >= 1


# -- command line errors ---------------------------------------------------------------------------------


@pytest.mark.parametrize(
    "args,message",
    [
        (["--methods", "pf-fov", "nonsense"], "unknown method 'nonsense'; known: pf-fov"),
        (["--methods", "pf-fov", "--checkpoint", "haven"], "METHOD=PATH"),
        (["--methods", "pf-fov", "--checkpoint", "haven=x.pt"], "not evaluated"),
        (["--methods", "haven"], "cannot build method 'haven'"),
        (["--methods", "pf-fov", "--reduced", "--episodes", "3"], "--reduced"),
        (["--methods", "pf-fov", "--maps", "5", "5"], "START < STOP"),
        (["--methods", "pf-fov", "pf-fov"], "twice"),
        (["--methods", "haven", "--checkpoint", "haven=a.pt", "--checkpoint", "haven=b.pt"], "--checkpoint is given more than once"),
    ],
)
def test_bad_command_lines_give_clear_errors(tmp_path: Path, capsys, args: list[str], message: str) -> None:
    assert main([*args, "--out", str(tmp_path)]) == 2
    assert message in capsys.readouterr().err
    assert not list(tmp_path.glob("episodes-*.csv"))


def test_a_second_run_on_the_same_directory_is_refused(tmp_path: Path) -> None:
    fd = os.open(tmp_path, os.O_RDONLY)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)  # what a running evaluation holds
        with pytest.raises(ConfigError, match="another evaluation"):
            evaluate(tiny(tmp_path))
    finally:
        os.close(fd)
    assert not list(tmp_path.glob("episodes-*.csv"))


def test_command_line_runs_the_reduced_flags(tmp_path: Path, capsys) -> None:
    args = ["--methods", "pf-fov", "--maps", "0", "1", "--episodes", "2", "--workers", "1", "--gallery-maps", "--no-progress"]
    code = main([*args, "--out", str(tmp_path)])
    assert code == 0
    printed = capsys.readouterr().out
    assert "| pf-fov | 2 |" in printed and "ran 2 episodes" in printed
    assert EvalConfig(reduced=True).map_seeds() == range(0, 10) and len(EvalConfig(reduced=True).episode_seeds()) == 5


def test_gallery_video_animates_each_gallery_episode_and_the_summary_links_it(tmp_path: Path) -> None:
    from PIL import Image

    cfg = tiny(tmp_path, maps=(0, 1), episodes=1, gallery_video=True, env=EnvConfig(world=dataclasses.replace(EnvConfig().world, max_steps=8)))
    evaluate(cfg)
    gif = tmp_path / "gallery" / "pf-fov-map0.gif"
    with Image.open(gif) as animation:
        assert animation.n_frames > 1
    assert "gallery/pf-fov-map0.gif" in (tmp_path / "summary.md").read_text()
    assert not list((tmp_path / "gallery").glob(".*tmp*")), "no temporary picture is left behind"


def test_a_moved_checkpoint_resumes_and_a_changed_one_is_refused(tmp_path: Path) -> None:
    torch.manual_seed(0)
    model = DTQN(ModelConfig())
    first = tmp_path / "run-a" / "checkpoint.pt"
    save_checkpoint(first, {"dqn": {"model": model_to_dict(model.cfg), "online": model.state_dict()}, "pipeline": pipeline_record(EnvConfig())})
    cfg = lambda ckpt: tiny(tmp_path / "eval", methods=("haven",), maps=(0, 1), episodes=1, gallery_maps=(), checkpoint=(f"haven={ckpt}",))  # noqa: E731
    assert evaluate(cfg(first)).ran == {"haven": 1}
    moved = tmp_path / "run-b" / "checkpoint.pt"  # a renamed run directory: the same weights
    moved.parent.mkdir()
    first.rename(moved)
    assert evaluate(cfg(moved)).skipped == {"haven": 1}
    other = DTQN(ModelConfig())  # other weights under the old name
    save_checkpoint(first, {"dqn": {"model": model_to_dict(other.cfg), "online": other.state_dict()}, "pipeline": pipeline_record(EnvConfig())})
    with pytest.raises(ConfigError, match="another configuration"):
        evaluate(cfg(first))
