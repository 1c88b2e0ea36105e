"""The per-method results files, ``OUT/episodes-<method>.csv``: one flushed row per finished episode, and
the resume state of an interrupted run (a torn last line, malformed rows and duplicates are dropped)."""

from __future__ import annotations

import csv
import dataclasses
import io
from pathlib import Path
from typing import Any

from common.runinfo import atomic_write_text

ID_COLUMNS = ("method", "map_seed", "episode_seed")
METRIC_COLUMNS = (
    "success", "collision", "collision_steps", "path_length", "time_to_goal", "exposure", "exposure_fraction",
    "min_clearance", "steps",
)
TIMING_COLUMNS = ("wall_s", "cpu_s", "load1")


@dataclasses.dataclass
class LoadedRows:
    rows: list[dict[str, Any]]
    torn: int = 0
    """A last line cut short by a crash (0 or 1)."""
    malformed: int = 0
    """Complete lines that did not parse (wrong fields, non-numbers, another method)."""
    duplicates: int = 0
    """Later rows of a unit already present (the first is kept)."""


class ResultsFileError(ValueError):
    """A results file that cannot be resumed from (e.g. its header is not ours)."""


def _parse_row(raw: dict[str, str], method: str) -> dict[str, Any] | None:
    if raw.get("method") != method or None in raw:
        return None
    try:
        row: dict[str, Any] = {"method": method, "map_seed": int(raw["map_seed"]), "episode_seed": int(raw["episode_seed"])}
        for key, value in raw.items():
            if key not in ID_COLUMNS:
                row[key] = float(value)
    except (KeyError, TypeError, ValueError):
        return None
    return row


def load_rows(path: str | Path, method: str) -> LoadedRows:
    """Read a method's results file, dropping (and counting) a torn last line, malformed rows and duplicates.

    When anything was dropped the file is rewritten (atomically) with the rows kept, so that appending to
    it goes on from a clean line end.
    """
    path = Path(path)
    if not path.exists():
        return LoadedRows([])
    text = path.read_text(errors="replace")
    torn = 0
    if text and not text.endswith("\n"):
        torn, text = 1, text[: text.rfind("\n") + 1]
    lines = io.StringIO(text, newline="")
    reader = csv.DictReader(lines)
    header = reader.fieldnames or []
    if not text:
        if torn:
            path.unlink()
        return LoadedRows([], torn=torn)
    missing = [c for c in (*ID_COLUMNS, *METRIC_COLUMNS) if c not in header]
    if missing:
        raise ResultsFileError(f"{path} is not an evaluation results file (no column {', '.join(missing)}); move it away")
    out = LoadedRows([], torn=torn)
    seen: set[tuple[int, int]] = set()
    for raw in reader:
        row = _parse_row(raw, method)
        if row is None:
            out.malformed += 1
            continue
        unit = (row["map_seed"], row["episode_seed"])
        if unit in seen:
            out.duplicates += 1
            continue
        seen.add(unit)
        out.rows.append(row)
    if out.torn or out.malformed or out.duplicates:
        buf = io.StringIO()
        writer = csv.DictWriter(buf, header, lineterminator="\n")
        writer.writeheader()
        writer.writerows({k: _cell(v) for k, v in row.items()} for row in out.rows)
        atomic_write_text(path, buf.getvalue())
    return out


def _cell(value: Any) -> str:
    return repr(float(value)) if isinstance(value, float) else str(value)


class ResultsWriter:
    """Appends rows to a method's results file, one flushed line per finished episode."""

    def __init__(self, path: Path):
        self.path = path
        self.file = None
        self.writer: csv.DictWriter | None = None

    def append(self, row: dict[str, Any]) -> None:
        if self.writer is None:
            header = self._existing_header()
            new = header is None
            if new:
                extras = sorted(k for k in row if k not in (*ID_COLUMNS, *METRIC_COLUMNS, *TIMING_COLUMNS))
                header = [*ID_COLUMNS, *METRIC_COLUMNS, *extras, *TIMING_COLUMNS]
            self.file = self.path.open("a", newline="")
            self.writer = csv.DictWriter(self.file, header, extrasaction="ignore", restval="nan", lineterminator="\n")
            if new:
                self.writer.writeheader()
        self.writer.writerow({k: _cell(v) for k, v in row.items()})
        self.file.flush()

    def _existing_header(self) -> list[str] | None:
        if not self.path.exists() or self.path.stat().st_size == 0:
            return None
        with self.path.open(newline="") as f:
            return next(csv.reader(f))

    def close(self) -> None:
        if self.file is not None:
            self.file.close()
