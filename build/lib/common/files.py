"""File helpers: atomic writes (readers see the old file or the new one, never a torn one, and a crash
mid-write leaves the previous file in place), writability checks, and the integrity check of zip archives."""

from __future__ import annotations

import contextlib
import os
import secrets
import stat
import tempfile
import zipfile
from collections.abc import Iterator
from pathlib import Path
from typing import IO


@contextlib.contextmanager
def atomic_write(path: str | Path, mode: str = "wb") -> Iterator[IO]:
    """Open a temp file beside `path` for writing; on success it is fsynced and renamed over `path`.

    The file gets the permissions a plain open() would give it: an existing file's mode, else 0o666 less the
    umask (mkstemp's 0o600 would hide results and checkpoints from the rest of a team)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.parent / f".{path.name}.{secrets.token_hex(6)}.tmp"
    fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o666)
    try:
        with os.fdopen(fd, mode) as f:
            with contextlib.suppress(FileNotFoundError):
                os.chmod(tmp, stat.S_IMODE(path.stat().st_mode))
            yield f
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def atomic_write_text(path: str | Path, text: str) -> None:
    with atomic_write(path, "w") as f:
        f.write(text)


def verify_zip(source) -> None:
    """torch files are zip archives, but torch.load does not check their CRCs: a flipped bit would load
    silently. Raises ValueError (or zipfile.BadZipFile) on any damaged member."""
    with zipfile.ZipFile(source) as archive:
        bad = archive.testzip()
    if bad is not None:
        raise ValueError(f"damaged member {bad}")


def check_writable_dir(directory: str | Path, what: str) -> Path:
    """Create ``directory`` if needed and prove a file can be written there, before any work whose output would
    otherwise be lost at the end. Raises ConfigError naming ``what`` (the option, e.g. '--run-dir')."""
    return _check_writable(Path(directory), Path(directory), what)


def check_writable_file(path: str | Path, what: str) -> Path:
    """:func:`check_writable_dir` for the directory of the file ``path``, which must not be a directory."""
    _check_writable(Path(path).parent, Path(path), what)
    return Path(path)


def _check_writable(directory: Path, shown: Path, what: str) -> Path:
    from common.config import ConfigError

    if shown != directory and shown.is_dir():
        raise ConfigError(f"{what} {shown} is a directory; give a file name")
    try:
        directory.mkdir(parents=True, exist_ok=True)
        # A real write, not os.access, which says yes to root on any permission bits.
        with tempfile.TemporaryFile(dir=directory):
            pass
    except FileExistsError:  # mkdir on a file
        raise ConfigError(f"{what} {shown}: cannot write there ({directory} is not a directory)") from None
    except OSError as exc:
        raise ConfigError(f"{what} {shown}: cannot write there ({exc.strerror or exc})") from None
    return directory
