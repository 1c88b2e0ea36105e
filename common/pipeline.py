"""What a checkpoint says about the pipeline its network was trained in (SPEC section 7): candidate
generator, feature schema with its names and scales, k, H, reward shaping and tracker. Everything that loads
a checkpoint (local runs, the evaluation tool, the bridge) builds its env from this record on its own world,
so a network never meets candidates or features it was not trained on."""

from __future__ import annotations

import dataclasses
from typing import Any

from common.config import ConfigError, EnvConfig, _from_mapping, paper_env, to_dict
from common.features import feature_names
from common.model import feature_normalization

PIPELINE_FIELDS = ("candidates", "reward", "controller", "tracker", "hiding")
"""The EnvConfig fields a checkpoint records; the world is the evaluator's."""


def settings_read(env: EnvConfig, own_tracker: bool = False) -> dict[str, Any]:
    """`env` as a dict without the settings a subgoal method in it does not read, so they cannot tell two
    pipelines apart: the hiding tracker's (`hiding`) when that tracker does not drive the method (under the
    potential field, or for a method with a tracker of its own, as lstm-mpc's MPPI), and the features' heading
    hypotheses (`candidates.feature_heading_spread`) when the features predict no exposure (the paper's), and
    the imagination's (`candidates.imagine_steps`, `imagine_draws`) under any schema but 'imagined'."""
    read = to_dict(env)
    if env.tracker != "hiding" or own_tracker:
        del read["hiding"]
    if env.candidates.features == "paper":
        del read["candidates"]["feature_heading_spread"]
    if env.candidates.features != "imagined":
        del read["candidates"]["imagine_steps"], read["candidates"]["imagine_draws"]
    return read


def pipeline_record(env: EnvConfig) -> dict[str, Any]:
    """The pipeline part of `env`, plus the feature schema's names and normalization (what a reader checks)."""
    record = {name: to_dict(env)[name] for name in PIPELINE_FIELDS}
    offsets, scales = feature_normalization(env.candidates.features)
    record["feature_names"] = list(feature_names(env.candidates.features))
    record["feature_offsets"], record["feature_scales"] = list(offsets), list(scales)
    return record


def env_from_record(record: dict[str, Any] | None, base: EnvConfig) -> EnvConfig:
    """`base` (its world) with the recorded pipeline. A checkpoint written before pipelines were recorded
    was trained in the paper configuration, the only one there was. Raises ConfigError when the record does
    not fit this code (unknown fields, or feature names that differ from the schema's)."""
    if record is None:
        return paper_env(base)
    if not isinstance(record, dict):
        raise ConfigError(f"pipeline record must be a table, got {type(record).__name__}")
    plain = {name: record[name] for name in PIPELINE_FIELDS if name in record}
    missing = sorted(set(PIPELINE_FIELDS) - set(plain))
    if missing:
        raise ConfigError(f"pipeline record lacks {', '.join(missing)}")
    if isinstance(plain["hiding"], dict) and "heading_spread" not in plain["hiding"]:
        plain["hiding"] = {**plain["hiding"], "heading_spread": ()}  # recorded before the option: constant velocity
    if isinstance(plain["candidates"], dict) and "feature_heading_spread" not in plain["candidates"]:
        plain["candidates"] = {**plain["candidates"], "feature_heading_spread": ()}  # the same, for the features
    data = {**to_dict(base), **plain}
    env = _from_mapping(EnvConfig, data, "checkpoint pipeline")
    try:
        names = list(feature_names(env.candidates.features))
    except ValueError as exc:
        raise ConfigError(f"checkpoint pipeline: {exc}") from None
    if record.get("feature_names", names) != names:
        raise ConfigError(
            f"the checkpoint's {env.candidates.features!r} features are {record['feature_names']}, "
            f"this code's are {names}"
        )
    return dataclasses.replace(env, world=base.world)
