"""The demonstration file (DQfD), the one format both sides share: `python -m actors.demos` writes it and the
learner reads it (learner/demos.py checks it against the run).

A compressed .npz with one array per replay field (``item/<name>``, the wire's item layout) and a JSON
``meta`` record naming the format and version, the pipeline the decisions were made in and how they were
made. Written atomically: a reader sees the old file or the new one, never a torn one.
"""

from __future__ import annotations

import io
import json
import zipfile
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from common.files import atomic_write

FORMAT = "haven-demos"
VERSION = 1


class DemoFileError(ValueError):
    """A demonstration file that cannot be read, or not by this code."""


def write_demo_file(path: str | Path, items: Mapping[str, np.ndarray], meta: Mapping[str, Any]) -> None:
    """Write ``items`` (field name -> (N, ...) array) and ``meta`` (format and version added) to ``path``."""
    buffer = io.BytesIO()
    record = {"format": FORMAT, "version": VERSION, **meta}
    np.savez_compressed(buffer, meta=np.array(json.dumps(record)), **{f"item/{k}": v for k, v in items.items()})
    with atomic_write(path) as f:
        f.write(buffer.getvalue())


def read_demo_file(path: str | Path) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
    """(meta, items) of the file at ``path``; DemoFileError if it is unreadable or of another format or version."""
    try:
        with np.load(path, allow_pickle=False) as archive:
            arrays = {name: archive[name] for name in archive.files}
    except (OSError, ValueError, zipfile.BadZipFile, EOFError) as exc:
        raise DemoFileError(f"{path}: not a readable demonstration file ({exc})") from None
    try:
        meta = json.loads(str(arrays.pop("meta")))
    except (KeyError, ValueError) as exc:
        raise DemoFileError(f"{path}: no readable 'meta' record ({exc})") from None
    if meta.get("format") != FORMAT or meta.get("version") != VERSION:
        raise DemoFileError(
            f"{path}: format {meta.get('format')!r} version {meta.get('version')!r}, this code reads "
            f"{FORMAT!r} version {VERSION}"
        )
    return meta, {name.removeprefix("item/"): a for name, a in arrays.items() if name.startswith("item/")}
