"""The learning curve from snapshots: the learner keeps them (real serial training), `python -m actors.curve`
evaluates them beside references on shared units (real evaluations) and tabulates ratios and paired
differences to the untrained network."""

from __future__ import annotations

import csv
import dataclasses
import math
import threading

import pytest

from actors.curve import find_snapshots, main, ratio_interval
from common.checkpoint import load_checkpoint, save_checkpoint
from common.config import ConfigError
from learner.__main__ import run
from tests.test_training import small_config


def test_the_learner_keeps_snapshots_and_the_curve_measures_them(tmp_path):
    run_dir = tmp_path / "run"
    cfg = small_config(run_dir, serial=True, max_updates=30, snapshot_every=20)
    run(cfg, threading.Event())
    untrained = run_dir / "snapshots" / "update-0000000.pt"
    written = untrained.stat().st_mtime_ns
    run(dataclasses.replace(cfg, resume=True, max_updates=45), threading.Event())
    assert untrained.stat().st_mtime_ns == written  # a resumed run keeps the untrained network it started from
    snapshots = find_snapshots(run_dir)
    assert [s.updates for s in snapshots] == [0, 20, 30, 40, 45]  # each run's last too
    state = load_checkpoint(snapshots[-1].path)
    assert set(state["dqn"]) == {"model", "online", "updates"}  # no target or optimizer: for evaluation only
    assert snapshots[0].episodes <= snapshots[-1].episodes and snapshots[0].policy == "haven"

    out = tmp_path / "curve"
    argv = ["--run-dir", str(run_dir), "--out", str(out), "--maps", "100", "102", "--episodes", "1",
            "--references", "goal", "straight=goal", "--workers", "1"]  # fmt: skip
    assert main(argv) == 0
    with open(out / "curve.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    assert [int(r["updates"]) for r in rows] == [0, 20, 30, 40, 45]
    first = float(rows[0]["ratio"])
    assert float(rows[0]["paired"]) == 0.0 and (first == 1.0 or math.isnan(first))  # nan: never seen on 2 units
    text = (out / "summary.md").read_text()
    assert "| goal |" in text and "| straight |" in text and "target" in text  # a reference under its own name and (out / "curve.png").stat().st_size > 0
    assert len((out / "eval" / "episodes-haven-u45.csv").read_text().splitlines()) == 1 + 2  # header and one per map
    assert main(argv) == 0  # a rerun resumes: nothing is run again, the same table


def test_the_ratio_resamples_maps_of_shared_units():
    base = [{"map_seed": m, "episode_seed": e, "exposure": 1.0 + m} for m in range(4) for e in range(2)]
    doubled = [{**r, "exposure": 2 * r["exposure"]} for r in base]
    assert ratio_interval(doubled, base) == (2.0, 2.0, 2.0)
    mixed = [{**r, "exposure": r["exposure"] * (1 if r["map_seed"] % 2 else 3)} for r in base]
    mean, lo, hi = ratio_interval(mixed, base)
    assert mean == pytest.approx(36 / 20) and lo <= mean <= hi and lo < hi  # (3 + 2 + 9 + 4) / (1 + 2 + 3 + 4)


def test_a_run_without_snapshots_or_with_a_foreign_file_is_a_clear_error(tmp_path, capsys):
    with pytest.raises(ConfigError, match="no snapshots"):
        find_snapshots(tmp_path)
    assert main(["--run-dir", str(tmp_path)]) == 2
    assert "--snapshot-every" in capsys.readouterr().err
    (tmp_path / "snapshots").mkdir()
    save_checkpoint(tmp_path / "snapshots" / "update-0000001.pt", {"weights": {}})
    with pytest.raises(ConfigError, match="without a learner's update count"):
        find_snapshots(tmp_path)
    (tmp_path / "snapshots" / "update-0000001.pt").write_bytes(b"torn")
    with pytest.raises(ConfigError, match="not a readable checkpoint"):
        find_snapshots(tmp_path)
