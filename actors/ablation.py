"""`python -m actors.ablation`: what each change of the default pipeline buys (SPEC section 7), measured.

Every row is one pipeline on the same (map, episode) units, evaluated with `actors.evaluate`:
- the paper's configuration, then the paper's with one change of the default, then the default, then the
  default with one change undone;
- in each, the trivial selector (`goal`: the tracker alone) and the fair oracle (`oracle`, SPEC section 8:
  the best any selector over those candidates and that tracker can do), plus the DTQN trained in that
  pipeline where `--checkpoint ROW=PATH` gives one (`haven-paper` in the paper's row, `haven` elsewhere;
  a checkpoint of another pipeline is refused).
The feature schema, the reward shaping and training options only change what a learner sees and is paid, so
they show in the trained column only; rows with the same pipeline share one measurement of goal and oracle.

    python -m actors.ablation --out docs/results/ablation --maps 0 40 --episodes 5 \\
        --checkpoint paper=runs/haven-paper/checkpoint.pt default=runs/haven/checkpoint.pt ...

Each row's outputs go to OUT/<row>/ (resumable like any evaluation); OUT/summary.md is the table.
"""

from __future__ import annotations

import dataclasses
import sys
from collections.abc import Callable
from pathlib import Path

from actors.evaluate import EvalConfig, MethodSummary, evaluate, summary_command
from common.checkpoint import CheckpointError, load_checkpoint
from common.config import PAPER_PRICES, ConfigError, EnvConfig, method_env, paper_env
from common.pipeline import env_from_record, settings_read
from common.runinfo import git_revision


def _candidates(env: EnvConfig, **changes) -> EnvConfig:
    return dataclasses.replace(env, candidates=dataclasses.replace(env.candidates, **changes))


def _reward(env: EnvConfig, **changes) -> EnvConfig:
    return dataclasses.replace(env, reward=dataclasses.replace(env.reward, **changes))


def _hiding(env: EnvConfig, **changes) -> EnvConfig:
    return dataclasses.replace(env, hiding=dataclasses.replace(env.hiding, **changes))


def paper_prices(env: EnvConfig) -> EnvConfig:
    """The paper's prices of a seen step and a contact (w_exposed 2, w_collision 5): the previous default,
    which the networks of the rows built on it were trained at."""
    return _reward(env, **PAPER_PRICES)


def constant_velocity_features(env: EnvConfig) -> EnvConfig:
    """The exposure features before their heading hypotheses: path_seen and stay_seen predicted with enemies
    moved on at constant velocity (what checkpoints recorded before the option were trained with)."""
    return _candidates(env, feature_heading_spread=())


def lookahead_features(env: EnvConfig) -> EnvConfig:
    """The previous default's features: via_seen and via_time priced on straight routes against the heading
    hypotheses instead of the tracker's imagined route against draws of the enemy dynamics."""
    return _candidates(env, features="lookahead")


def exposure_features(env: EnvConfig) -> EnvConfig:
    """An earlier default's 21 features: the route's 15 s lookahead (`via_seen`, `via_time`) left out."""
    return _candidates(env, features="exposure")


def constant_velocity(env: EnvConfig) -> EnvConfig:
    """The hiding tracker and the features before heading hypotheses: enemies moved on at constant velocity,
    exposure weight 12, the exposure features (what checkpoints recorded before these options were trained
    with)."""
    return _hiding(constant_velocity_features(exposure_features(env)), heading_spread=(), w_exposure=12.0)


COVER = {"generator": "cover", "max_candidates": 15}


def default_cv(env: EnvConfig) -> EnvConfig:
    """Row default-cv, the anchor of the default-cv* rows: the constant-velocity default at the paper's prices,
    which its networks were trained at."""
    return constant_velocity(paper_prices(env))


ROWS: tuple[tuple[str, str, Callable[[EnvConfig], EnvConfig], str], ...] = (
    ("paper", "the paper's configuration (SPEC sections 2-3)", paper_env, "haven-paper"),
    ("paper+hiding", "paper, with the hiding tracker", lambda e: dataclasses.replace(paper_env(e), tracker="hiding"), ""),
    ("paper+cover", "paper, with the cover candidates", lambda e: _candidates(paper_env(e), **COVER), ""),
    ("paper+H8", "paper, with H = 8", lambda e: _candidates(paper_env(e), decision_steps=8), ""),
    ("default", "the default (hiding tracker with heading hypotheses, H = 8, imagined features, goal shaping, a seen step priced 30; the paper's candidates)", lambda e: e, "haven"),
    ("default-prices", "default, at the paper's prices of a seen step and a contact (w_exposed 2, w_collision 5: the previous default, which the rows below it but the exposed6 ones build on)", paper_prices, "haven"),
    ("default-imagined", "default-prices, with the lookahead features (straight routes on heading hypotheses: the default before the imagined features)", lambda e: lookahead_features(paper_prices(e)), "haven"),
    ("default-exposure", "default-prices, with the exposure features (no route lookahead: an earlier default)", lambda e: exposure_features(paper_prices(e)), "haven"),
    ("default-pf", "default, with the potential field", lambda e: dataclasses.replace(e, tracker="pf"), ""),
    ("default-H20", "default, with H = 20", lambda e: _candidates(e, decision_steps=20), ""),
    ("default+cover", "default-prices, with the cover candidates (C = 15)", lambda e: _candidates(paper_prices(e), **COVER), "haven"),
    ("default+wait", "default-prices, with a wait candidate (for H steps the tracker holds where the agent is, moving only to leave a cone)", lambda e: _candidates(paper_prices(e), wait=True), "haven"),
    ("default+exposed6", "default, exposure and contact penalties x3 of the paper's (w_exposed 6, w_collision 15)", lambda e: _reward(e, w_exposed=6.0, w_collision=15.0), "haven"),
    ("default+3step", "default-prices, trained with 3-step returns (--actor.n-step 3)", paper_prices, "haven"),
    ("default+target2000", "default-prices, trained with the target network copied every 2,000 updates instead of 500 (--dqn.target-period 2000)", paper_prices, "haven"),
    ("default-exposure+drift-features", "default-exposure, with path_seen and stay_seen predicted along the tracker's heading hypotheses (feature_heading_spread -1 0 1)", lambda e: _candidates(exposure_features(paper_prices(e)), feature_heading_spread=(-1.0, 0.0, 1.0)), "haven"),
    ("default-cv", "default-prices, the hiding tracker at constant velocity (no heading hypotheses, exposure weight 12, the exposure features: an earlier default)", default_cv, "haven"),
    ("default-cv-H20", "default-cv, with H = 20", lambda e: _candidates(default_cv(e), decision_steps=20), ""),
    ("default-cv+cover", "default-cv, with the cover candidates (C = 15)", lambda e: _candidates(default_cv(e), **COVER), "haven"),
    ("default-cv+exposed6", "default-cv, exposure and contact penalties x3 of the paper's (w_exposed 6, w_collision 15)", lambda e: _reward(constant_velocity(e), w_exposed=6.0, w_collision=15.0), "haven"),
    ("default-cv+3step", "default-cv, trained with 3-step returns (--actor.n-step 3)", default_cv, "haven"),
    ("default-cv+dqfd", "default-cv, trained with oracle demonstrations (DQfD, --demos.path)", default_cv, "haven"),
)  # fmt: skip
"""(directory, description, the row's env from the default one, the trained method of that pipeline)."""


@dataclasses.dataclass
class AblationConfig:
    """`python -m actors.ablation`: each pipeline change's effect, with the goal selector and the oracle."""

    out: str = "runs/ablation"
    """Output directory: one evaluation directory per row and summary.md."""
    maps: tuple[int, int] = (0, 20)
    """Map seeds [start, stop) (evaluation maps)."""
    episodes: int = 5
    """Episodes per map."""
    rows: tuple[str, ...] = ()
    """Rows to run (directory names of ROWS); empty = all."""
    checkpoint: tuple[str, ...] = ()
    """Trained DTQNs as ROW=PATH (e.g. paper=runs/haven-paper/checkpoint.pt default=runs/haven/checkpoint.pt):
    the network is evaluated in that row; it must have been trained in the row's pipeline."""
    workers: int = 2
    """Worker processes per evaluation."""
    oracle_lookahead: int = 20
    """The oracle's lookahead in low-level steps (the same in every row, whatever its H)."""


def _check_pipeline(row: str, path: str, env: EnvConfig) -> None:
    """Refuse a checkpoint trained in another pipeline than its row's (the row would be mislabelled)."""
    try:
        record = load_checkpoint(path).get("pipeline")
    except CheckpointError as exc:
        raise ConfigError(f"--checkpoint {row}: {exc}") from None
    trained = env_from_record(record, EnvConfig())
    if settings_read(trained) != settings_read(env):
        raise ConfigError(f"--checkpoint {row}={path} was trained in another pipeline than the row {row!r}")


def run(cfg: AblationConfig) -> list[tuple[str, str, dict[str, MethodSummary]]]:
    known = [name for name, *_ in ROWS]
    unknown = sorted(set(cfg.rows) - set(known))
    if unknown:
        raise ConfigError(f"unknown ablation rows {unknown}; known: {', '.join(known)}")
    trained = dict(item.split("=", 1) for item in cfg.checkpoint if "=" in item)
    if len(trained) != len(cfg.checkpoint) or not set(trained) <= set(known):
        raise ConfigError(f"--checkpoint takes ROW=PATH, ROW one of {', '.join(known)}")
    rows = [row for row in ROWS if not cfg.rows or row[0] in cfg.rows]
    for name, _, make_env, method in rows:
        if name in trained:
            _check_pipeline(name, trained[name], method_env(method, make_env(EnvConfig())))
    measured: list[tuple[EnvConfig, dict[str, MethodSummary]]] = []  # goal and oracle, by pipeline
    results = []
    for name, description, make_env, method in rows:
        env = make_env(EnvConfig())
        # Neither goal nor the oracle reads the reward or the features, so rows that differ only in those or
        # in training options share one measurement of the two.
        acting = dataclasses.replace(
            _candidates(env, features=EnvConfig().candidates.features, feature_heading_spread=()), reward=EnvConfig().reward
        )
        same = next((found for pipeline, found in measured if pipeline == acting), None)
        methods = ([] if same else ["goal", "oracle"]) + ([method] if name in trained else [])
        by_method = dict(same or {})
        print(f"== {name}: {description}", flush=True)
        if methods:
            eval_cfg = EvalConfig(
                methods=tuple(methods), maps=cfg.maps, episodes=cfg.episodes, workers=cfg.workers,
                out=str(Path(cfg.out) / name), gallery_maps=(), env=env,
                checkpoint=(f"{method}={trained[name]}",) if name in trained else (),
                option=(f"oracle.lookahead={cfg.oracle_lookahead}",) if "oracle" in methods else (),
            )  # fmt: skip
            by_method.update({s.method: s for s in evaluate(eval_cfg).summaries})
        if same is None:
            measured.append((acting, {m: by_method[m] for m in ("goal", "oracle")}))
        results.append((name, description, by_method))
    return results


def summary(cfg: AblationConfig, results: list[tuple[str, str, dict[str, MethodSummary]]]) -> str:
    n = (cfg.maps[1] - cfg.maps[0]) * cfg.episodes
    lines = [
        "# Ablation: what each change of the default pipeline buys",
        "",
        f"Maps {cfg.maps[0]}..{cfg.maps[1] - 1} x {cfg.episodes} episodes ({n} units, the same in every row); "
        f"code {git_revision()}. Exposure in s (mean [95 % map-bootstrap interval]) and success. `goal`: the "
        "tracker alone; `oracle`: the fair lookahead oracle (uses the simulator, not deployable; lookahead "
        f"{cfg.oracle_lookahead} steps); `trained`: the DTQN trained in that pipeline. Generated by "
        "`python -m actors.ablation`; see docs/evaluation.md.",
        "",
        "| row | pipeline | goal exposure | oracle exposure | trained exposure | success goal / oracle / trained |",
        "|---|---|---:|---:|---:|---|",
    ]

    def cell(s: MethodSummary | None) -> str:
        if s is None:
            return "-"
        e = s.metrics["exposure"]
        return f"{e.mean:.2f} [{e.lo:.2f}, {e.hi:.2f}]"

    for name, description, by_method in results:
        trained = by_method.get("haven") or by_method.get("haven-paper")  # the row's trained method
        rates = " / ".join(f"{s.metrics['success'].mean:.3f}" if s else "-" for s in (by_method.get("goal"), by_method.get("oracle"), trained))
        lines.append(
            f"| {name} | {description} | {cell(by_method.get('goal'))} | {cell(by_method.get('oracle'))} | "
            f"{cell(trained)} | {rates} |"
        )
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    return summary_command(AblationConfig, argv, __doc__, lambda cfg: summary(cfg, run(cfg)))


if __name__ == "__main__":
    sys.exit(main())
