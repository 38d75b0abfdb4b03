"""The run folder of a command (``--out`` or ``--resume``): checked writable before any work and locked for the
run, so that two runs never write into one folder.

``run_folder(path, flag, command)`` is a context manager: it creates the folder (a ValueError naming ``flag`` if
that is impossible: an existing file, ``/dev/null``, a read-only or missing parent), takes the lock file
``.lock`` in it and releases it when the block ends. The lock is an exclusive ``flock`` on that file, which the
kernel drops when its process dies, however it dies; the file also names its holder (pid, host, command, start
time) for the message that refuses a second run. Where the file system has no ``flock``, a lock whose pid is
not alive on this host is taken over, and one of another host refuses the run (naming the file to delete).
A folder the run created and left empty (it failed before writing anything) is removed.
"""

from __future__ import annotations

import errno
import fcntl
import json
import os
import socket
import time
from contextlib import contextmanager
from pathlib import Path
from typing import Iterator, Optional

LOCK_NAME = ".lock"


class FolderInUse(ValueError):
    """The run folder is locked by another live run."""


def _holder_text(path: Path) -> str:
    try:
        h = json.loads(path.read_text())
        return f"{h['command']}, pid {h['pid']} on host {h['host']}, since {h['started']}"
    except (OSError, ValueError, KeyError, TypeError):
        return "a run whose lock file cannot be read"


def _pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def _stale_without_flock(path: Path) -> bool:
    """Where flock is unavailable: whether the lock file names a dead process of this host (else it is held,
    or held on another host, which cannot be checked from here)."""
    try:
        h = json.loads(path.read_text())
        return h["host"] == socket.gethostname() and not _pid_alive(int(h["pid"]))
    except (OSError, ValueError, KeyError, TypeError):
        return False


def _make_folder(path: Path, flag: str) -> bool:
    """Create ``path`` (and its parents) if missing; returns whether it was created. ValueError naming ``flag``."""
    if path.exists() and not path.is_dir():
        raise ValueError(f"{flag} = {path}: exists and is not a folder; name a folder (new or a run's)")
    if path.is_dir():
        return False
    try:
        path.mkdir(parents=True)
    except FileExistsError:
        return False
    except OSError as err:
        raise ValueError(f"{flag} = {path}: cannot create the folder ({err.strerror}); name a writable "
                         f"folder") from None
    return True


def acquire(folder: Path, flag: str, command: str) -> int:
    """Take the lock of ``folder`` (an existing folder); returns the open descriptor that holds it. FolderInUse
    naming the holder if a live run holds it; ValueError naming ``flag`` if the folder is not writable."""
    path = folder / LOCK_NAME
    for _ in range(10):     # retried only if the file was replaced between open and flock
        try:
            fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o644)
        except OSError as err:
            raise ValueError(f"{flag} = {folder}: cannot write into the folder ({err.strerror}); name a "
                             f"writable folder") from None
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError as err:
            if err.errno in (errno.EWOULDBLOCK, errno.EAGAIN, errno.EACCES):
                os.close(fd)
                raise FolderInUse(f"{flag} = {folder}: in use by another run ({_holder_text(path)}); wait for it "
                                  f"to end or use another {flag}") from None
            if os.fstat(fd).st_size and not _stale_without_flock(path):   # no flock here: pid and host decide
                os.close(fd)
                raise FolderInUse(f"{flag} = {folder}: in use by another run ({_holder_text(path)}); if that run "
                                  f"is gone, delete {path}") from None
        try:
            same = os.fstat(fd).st_ino == os.stat(path).st_ino
        except FileNotFoundError:
            same = False
        if not same:          # the previous holder removed the file after we opened it: take the new one
            os.close(fd)
            continue
        holder = dict(pid=os.getpid(), host=socket.gethostname(), command=command,
                      started=time.strftime("%Y-%m-%d %H:%M:%S"))
        os.ftruncate(fd, 0)
        os.write(fd, json.dumps(holder).encode())
        os.fsync(fd)
        return fd
    raise FolderInUse(f"{flag} = {folder}: its lock file {path} keeps changing; is another run starting there?")


def release(folder: Path, fd: int) -> None:
    """Remove the lock file (while still holding it) and drop the lock."""
    try:
        os.unlink(folder / LOCK_NAME)
    except FileNotFoundError:
        pass
    os.close(fd)


@contextmanager
def run_folder(path: Path, flag: str, command: str, lock: bool = True) -> Iterator[Path]:
    """``path`` created and locked for the block (``lock`` False: only created, e.g. on a process that does not
    write); a folder created here that is empty when the block fails is removed."""
    created = _make_folder(path, flag)
    fd: Optional[int] = None
    try:
        fd = acquire(path, flag, command) if lock else None
        yield path
    except BaseException:
        if fd is not None:
            release(path, fd)
            fd = None
        if created and path.is_dir() and not any(path.iterdir()):
            path.rmdir()
        raise
    finally:
        if fd is not None:
            release(path, fd)
