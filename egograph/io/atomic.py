"""Safe file output: a reader never sees a half-written file, and no output
replaces something that is not a file.

:func:`atomic_output` writes into a temporary file beside the target and
renames it over the target only once it is complete. The temporary's name
says who made it (``.<name>.egograph-<host>-<pid>-<random>.tmp``), so that a
later write to the same path removes the ones that a killed process (SIGKILL,
power loss) left behind; a write interrupted by an exception, Ctrl-C or
SIGTERM (the CLI turns it into an exception) removes its own.

:func:`check_output` is the same writer's checks done before any work: a job
that would find its output directory unwritable only after an hour's solve
finds it at the start.
"""

from __future__ import annotations

import contextlib
import logging
import os
import re
import socket
import stat
import tempfile
import time
from collections.abc import Iterator
from pathlib import Path
from typing import IO

log = logging.getLogger(__name__)

__all__ = ["OutputError", "atomic_output", "check_output"]

LEGACY_TEMP_AGE_S = 600.0
"""A temporary of the older naming (no owner in its name) is stale after this long [s]."""


class OutputError(OSError):
    """An output path cannot be written; the message names the path as the user gave it."""


def _host() -> str:
    return re.sub(r"[^A-Za-z0-9]", "_", socket.gethostname()) or "host"


def _is_devnull(path: Path) -> bool:
    try:
        return os.path.samefile(path, os.devnull)
    except OSError:
        return False


def _kind(mode: int) -> str:
    for test, name in ((stat.S_ISFIFO, "a FIFO"), (stat.S_ISCHR, "a character device"), (stat.S_ISBLK, "a block device"),
                       (stat.S_ISSOCK, "a socket"), (stat.S_ISDIR, "a directory")):
        if test(mode):
            return name
    return "not a regular file"


def _target(path: str | os.PathLike) -> tuple[Path, bool]:
    """The file to replace (symbolic links followed) and whether it is the null device.

    Raises OutputError for an existing target that is not a regular file
    (a FIFO, a device, a directory): renaming over it would replace it.
    """
    given = Path(path)
    real = Path(os.path.realpath(given))
    try:
        mode = real.stat().st_mode
    except FileNotFoundError:
        return real, False
    except OSError as exc:
        raise OutputError(f"{given}: cannot be written ({exc.strerror or exc})") from None
    if stat.S_ISREG(mode):
        return real, False
    if _is_devnull(real):
        return real, True
    raise OutputError(f"{given} exists and is {_kind(mode)}, not a regular file: refusing to replace it")


def check_output(path: str | os.PathLike) -> None:
    """Raise OutputError unless :func:`atomic_output` could write ``path`` now.

    Checks the target (see :func:`_target`) and writes and removes a probe
    file in the nearest existing folder (permissions alone do not tell:
    read-only mounts, root, ACLs).
    """
    given = Path(path)
    target, devnull = _target(given)
    if devnull:
        return
    folder = target.parent
    while not folder.exists():
        folder = folder.parent
    if not folder.is_dir():
        raise OutputError(f"{given}: cannot be written: {folder} is not a folder")
    try:
        fd, probe = tempfile.mkstemp(prefix=f".{target.name}.egograph-probe-", suffix=".tmp", dir=folder)
        os.close(fd)
        os.unlink(probe)
    except OSError as exc:
        raise OutputError(f"{given}: cannot be written: folder {folder} is not writable ({exc.strerror or exc})") from None


def _remove_stale_temporaries(target: Path) -> None:
    """Remove temporaries of earlier writes to ``target`` whose process is gone."""
    ours = re.compile(rf"\.{re.escape(target.name)}\.egograph-(?P<host>[A-Za-z0-9_]+)-(?P<pid>\d+)-[a-z0-9_]+\.tmp")
    legacy = re.compile(rf"\.{re.escape(target.name)}\.[a-z0-9_]{{8}}\.tmp")
    try:
        names = os.listdir(target.parent)
    except OSError:
        return
    host, now = _host(), time.time()
    for name in names:
        m = ours.fullmatch(name)
        path = target.parent / name
        if m is not None:
            if m["host"] != host or _alive(int(m["pid"])):
                continue
        elif legacy.fullmatch(name) is None:
            continue
        else:
            with contextlib.suppress(OSError):
                if now - path.stat().st_mtime < LEGACY_TEMP_AGE_S:
                    continue
        with contextlib.suppress(OSError):
            size = path.stat().st_size
            path.unlink()
            log.warning("removed %s (%.1f MB), left by an interrupted write of %s", path, size / 1e6, target)


def _alive(pid: int) -> bool:
    if pid == os.getpid():
        return True
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True  # another user's process
    return True


@contextlib.contextmanager
def atomic_output(path: str | os.PathLike, mode: str = "wb") -> Iterator[IO]:
    """Open a temporary file beside ``path``; on success fsync it and rename
    it over ``path``; on any exception (KeyboardInterrupt and SystemExit
    included) remove it and leave ``path`` untouched.

    ``path`` may be a symbolic link (its target is replaced) or the null
    device (written through, no rename). Raises OutputError, naming ``path``,
    when it is something else that is not a regular file or cannot be written.
    """
    given = Path(path)
    target, devnull = _target(given)
    if devnull:
        with open(target, mode) as f:
            yield f
        return
    try:
        target.parent.mkdir(parents=True, exist_ok=True)
        _remove_stale_temporaries(target)
        fd, tmp = tempfile.mkstemp(prefix=f".{target.name}.egograph-{_host()}-{os.getpid()}-", suffix=".tmp",
                                   dir=target.parent)
    except OSError as exc:
        raise OutputError(f"{given}: cannot be written ({exc.strerror or exc})") from None
    os.chmod(tmp, 0o666 & ~_umask())  # mkstemp makes 0600; an output file gets the usual mode
    try:
        with os.fdopen(fd, mode) as f:
            yield f
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, target)
    except BaseException as exc:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        if isinstance(exc, OSError) and not isinstance(exc, OutputError):
            raise OutputError(f"{given}: writing failed ({exc.strerror or exc})") from exc
        raise


def _umask() -> int:
    """The process's file-creation mask (read by setting and restoring it)."""
    mask = os.umask(0o022)
    os.umask(mask)
    return mask
