"""Atomic checkpoints: model, target, optimizer, counters, schedules and config in one torch file.

Written to a temp file, fsynced, then renamed over `checkpoint.pt`, so a crash mid-write leaves the previous
checkpoint intact. Loaded with `weights_only=True` (plain tensors, numbers, strings, lists and dicts only):
nothing in a checkpoint is unpickled as code.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import torch

from common.files import atomic_write, verify_zip

FORMAT = "haven-checkpoint-v1"
SNAPSHOT_DIR = "snapshots"
"""Where in a run directory the learner keeps its snapshots, `update-<n>.pt`: checkpoints of the online
network alone (`LearnerConfig.snapshot_every`), which every tool that evaluates reads."""


class CheckpointError(ValueError):
    """A checkpoint that is missing, truncated, corrupt or of another format."""


def save_checkpoint(path: str | Path, state: dict[str, Any]) -> None:
    with atomic_write(path) as f:
        torch.save({"format": FORMAT, **state}, f)


def load_checkpoint(path: str | Path) -> dict[str, Any]:
    path = Path(path)
    if not path.exists():
        raise CheckpointError(f"no checkpoint at {path}")
    try:
        verify_zip(path)
        state = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:  # torch raises many types for truncated or hostile files
        raise CheckpointError(f"{path} is not a readable checkpoint ({type(exc).__name__}: {exc})") from None
    if not isinstance(state, dict) or state.get("format") != FORMAT:
        raise CheckpointError(f"{path} is not a {FORMAT} file")
    return state
