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


def _dead_pid() -> int:
    import subprocess
    import sys

    child = subprocess.Popen([sys.executable, "-c", "pass"])
    child.wait()
    return child.pid


def test_stale_temporaries_of_killed_writes_are_removed(tmp_path, caplog):
    from egograph.io.atomic import _host

    path = tmp_path / "out.mcap"
    stale = tmp_path / f".out.mcap.egograph-{_host()}-{_dead_pid()}-abc123.tmp"
    live = tmp_path / f".out.mcap.egograph-{_host()}-{os.getppid()}-def456.tmp"  # a running process's write
    other_host = tmp_path / f".out.mcap.egograph-elsewhere-{_dead_pid()}-ghi789.tmp"
    legacy = tmp_path / ".out.mcap.k2j4h5g6.tmp"
    someone_elses = tmp_path / ".out.mcap.notes.tmp"
    for p in (stale, live, other_host, legacy, someone_elses):
        p.write_bytes(b"x" * 100)
    old = os.stat(legacy).st_mtime - 3600
    os.utime(legacy, (old, old))
    with atomic_output(path, "w") as f:
        f.write("new")
    left = sorted(p.name for p in tmp_path.iterdir())
    assert left == sorted(["out.mcap", live.name, other_host.name, someone_elses.name])
    assert "left by an interrupted write" in caplog.text


def test_a_symbolic_link_has_its_target_replaced(tmp_path):
    target = tmp_path / "real.txt"
    target.write_text("old")
    link = tmp_path / "link.txt"
    link.symlink_to(target)
    with atomic_output(link, "w") as f:
        f.write("new")
    assert link.is_symlink() and target.read_text() == "new"


def test_the_null_device_is_written_through():
    with atomic_output(os.devnull, "w") as f:
        f.write("nothing")
    assert stat.S_ISCHR(os.stat(os.devnull).st_mode)


def test_something_that_is_not_a_file_is_never_replaced(tmp_path):
    from egograph.io.atomic import OutputError, check_output

    fifo = tmp_path / "fifo"
    os.mkfifo(fifo)
    for check in (check_output, lambda p: atomic_output(p).__enter__()):
        with pytest.raises(OutputError, match=f"{fifo} exists and is a FIFO"):
            check(fifo)
    assert stat.S_ISFIFO(os.stat(fifo).st_mode)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["fifo"]


def test_errors_name_the_path_not_the_temporary(tmp_path):
    from egograph.io.atomic import OutputError, check_output

    blocker = tmp_path / "file"
    blocker.write_text("")
    for check in (check_output, lambda p: atomic_output(p).__enter__()):
        with pytest.raises(OutputError, match=rf"^{blocker}/out.txt: ") as info:
            check(blocker / "out.txt")
        assert ".tmp" not in str(info.value)
