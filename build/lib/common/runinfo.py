"""What a run records next to its outputs: the resolved config, the git revision and package versions."""

from __future__ import annotations

import json
import platform
import subprocess
import sys
from importlib import metadata
from pathlib import Path
from typing import Any

from common.files import atomic_write_text

PACKAGES = (
    "haven-nav", "torch", "numpy", "numba", "eclipse-zenoh", "pymunk", "shapely", "msgpack", "mcap", "gymnasium", "rosbags"
)  # fmt: skip


def git_revision() -> str:
    """The source tree's commit (with '-dirty' when it has local changes), or 'unknown'."""
    root = Path(__file__).resolve().parents[1]
    try:
        rev = subprocess.run(["git", "rev-parse", "HEAD"], cwd=root, capture_output=True, text=True, timeout=5, check=True).stdout.strip()
        dirty = subprocess.run(["git", "status", "--porcelain"], cwd=root, capture_output=True, text=True, timeout=5).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        return "unknown"
    return rev + ("-dirty" if dirty else "")


def package_versions() -> dict[str, str]:
    out = {}
    for name in PACKAGES:
        try:
            out[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            out[name] = "not installed"
    return out


def write_run_record(run_dir: str | Path, config: dict[str, Any], role: str) -> Path:
    """run_dir/run-<role>.json: config, git revision, package versions, Python and platform, command line."""
    record = {
        "role": role,
        "config": config,
        "git_revision": git_revision(),
        "packages": package_versions(),
        "python": sys.version,
        "platform": platform.platform(),
        "argv": sys.argv,
    }
    path = Path(run_dir) / f"run-{role}.json"
    atomic_write_text(path, json.dumps(record, indent=2, default=str))
    return path
