"""Atomic output: all or nothing, with the usual file mode."""

import os
import stat

import pytest

from egograph.io.atomic import atomic_output


def test_complete_file_with_the_umask_mode(tmp_path):
    path = tmp_path / "out.txt"
    old = os.umask(0o022)
    try:
        with atomic_output(path, "w") as f:
            f.write("done\n")
    finally:
        os.umask(old)
    assert path.read_text() == "done\n"
    assert stat.S_IMODE(path.stat().st_mode) == 0o644
    assert [p.name for p in tmp_path.iterdir()] == ["out.txt"]


def test_failure_leaves_the_old_file_and_no_temporary(tmp_path):
    path = tmp_path / "out.txt"
    path.write_text("old")
    with pytest.raises(RuntimeError):
        with atomic_output(path, "w") as f:
            f.write("half")
            raise RuntimeError("disk full")
    assert path.read_text() == "old"
    assert [p.name for p in tmp_path.iterdir()] == ["out.txt"]
