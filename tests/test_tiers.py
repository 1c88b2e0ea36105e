"""`python -m actors.tiers` on real worlds: one evaluation per tier, labelled methods, and the side-by-side table."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from actors.evaluate import EvalConfig, evaluate
from actors.tiers import main as tiers_main
from common.config import ConfigError


def test_tiers_run_each_world_and_tabulate_them_with_labelled_methods(tmp_path: Path) -> None:
    out = tmp_path / "tiers"
    argv = ["--out", str(out), "--tiers", "default", "swarm", "--methods", "goal", "again=goal", "--maps", "0", "2",
            "--episodes", "1", "--workers", "1", "--gallery-maps", "--no-progress"]  # fmt: skip
    assert tiers_main(argv) == 0
    summary = (out / "summary.md").read_text()
    assert "| method | default | swarm |" in summary
    rows = {line.split(" | ")[0]: line for line in summary.splitlines() if line.startswith("| goal ") or line.startswith("| again ")}
    assert set(rows) == {"| goal", "| again"}
    for tier in ("default", "swarm"):
        assert f"World: `{tier}`" in (out / tier / "summary.md").read_text()
        # A label runs the same method: the same episodes give the same rows.
        goal, again = ((out / tier / f"episodes-{m}.csv").read_text().splitlines() for m in ("goal", "again"))
        strip = lambda lines: [line.split(",")[1:12] for line in lines[1:]]  # noqa: E731 - drop the method column and timings
        assert strip(goal) == strip(again)
    record = json.loads((out / "swarm" / "run-eval.json").read_text())["config"]["env"]["world"]
    assert record["preset"] == "swarm" and record["n_enemies"] == [11, 11]


@pytest.mark.parametrize(
    "methods, says",
    [(("goal", "goal=goal"), "listed twice"), (("mine=nothing",), "unknown method 'nothing'"), (("a b=goal",), "cannot name")],
)
def test_bad_method_labels_are_refused(tmp_path: Path, methods: tuple[str, ...], says: str) -> None:
    with pytest.raises(ConfigError, match=says):
        evaluate(EvalConfig(methods=methods, maps=(0, 1), episodes=1, workers=1, out=str(tmp_path), gallery_maps=()))


def test_unknown_tiers_are_refused(capsys) -> None:
    assert tiers_main(["--tiers", "arena", "--out", "/nonexistent"]) == 2
    assert "unknown tiers" in capsys.readouterr().err
