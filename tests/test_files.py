"""common/files.py: atomic writes keep the permissions a plain open() gives, and leave no torn file."""

from __future__ import annotations

import os
import stat

import pytest

from common.files import atomic_write, atomic_write_text


def mode(path) -> int:
    return stat.S_IMODE(os.stat(path).st_mode)


def test_a_new_file_gets_the_umask_mode_and_an_existing_file_keeps_its_own(tmp_path):
    old = os.umask(0o027)
    try:
        atomic_write_text(tmp_path / "new.txt", "a")
        (tmp_path / "plain.txt").write_text("a")
        assert mode(tmp_path / "new.txt") == mode(tmp_path / "plain.txt") == 0o640
    finally:
        os.umask(old)
    os.chmod(tmp_path / "new.txt", 0o604)
    atomic_write_text(tmp_path / "new.txt", "b")
    assert (tmp_path / "new.txt").read_text() == "b" and mode(tmp_path / "new.txt") == 0o604


def test_a_write_that_raises_leaves_the_previous_file_and_no_temp_file(tmp_path):
    target = tmp_path / "state.bin"
    target.write_bytes(b"previous")
    with pytest.raises(RuntimeError), atomic_write(target) as f:
        f.write(b"half")
        raise RuntimeError("crash mid-write")
    assert target.read_bytes() == b"previous"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["state.bin"]
