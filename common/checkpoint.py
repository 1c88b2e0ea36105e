"""Atomic checkpoints: model, target, optimizer, counters, schedules and config in one torch file.

Written to a temp file, fsynced, then renamed over `checkpoint.pt`, so a crash mid-write leaves the previous
checkpoint intact. Loaded with `weights_only=True` (plain tensors, numbers, strings, lists and dicts only):
nothing in a checkpoint is unpickled as code.
"""

from __future__ import annotations

import zipfile
from pathlib import Path
from typing import Any

import torch

from common.files import atomic_write

FORMAT = "haven-checkpoint-v1"


class CheckpointError(ValueError):
    """A checkpoint that is missing, truncated, corrupt or of another format."""


def verify_zip(source) -> None:
    """torch files are zip archives, but torch.load does not check their CRCs: a flipped bit would load
    silently. Raises ValueError (or zipfile.BadZipFile) on any damaged member."""
    with zipfile.ZipFile(source) as archive:
        bad = archive.testzip()
    if bad is not None:
        raise ValueError(f"damaged member {bad}")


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


def load_dtqn(path: str | Path):
    """The online DTQN of a learner checkpoint, rebuilt from the hyperparameters it carries, in eval mode."""
    from common.lstm_model import load_q_network

    model = load_q_network(path)
    if model.cfg.arch != "dtqn":
        raise CheckpointError(f"{path} holds a {model.cfg.arch!r} network, not a DTQN")
    return model
