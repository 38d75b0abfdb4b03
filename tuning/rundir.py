"""The run folder of a command (``--out`` or ``--resume``): checked before any work, owned by one command, locked
for the run, and left as it was by a run that was refused.

``run_folder(path, flag, command)`` is a context manager yielding a ``RunFolder``:

- **Whose folder.** A new or empty folder, or one whose ``run.json`` (the manifest) names the same command, is
  taken; any other non-empty folder (another command's run, the user's own files, a run folder of an elppc older
  than 0.3.0) is refused without touching its files. ``--resume`` needs the command's manifest.
- **No links.** Every entry of the folder is checked not to be a symbolic link (``refuse_links``), and the files
  of a run are opened with ``O_NOFOLLOW`` (the lock here, ``tuning.outputs.atomic_open`` for the rest): nothing
  is ever written or read through a link, so nothing outside the folder is touched.
- **Lock.** An exclusive ``flock`` on ``.lock`` in the folder, which the kernel drops when its process dies,
  however it dies; the file names its holder (pid, host, command, start time) for the message that refuses a
  second run. Where the file system has no ``flock``, a lock whose pid is not alive on this host is taken over,
  and one of another host refuses the run (naming the file to delete).
- **Start.** ``RunFolder.begin(settings)`` marks the folder as holding a run: it writes the manifest with the
  SHA-256 and the text of each settings file (the saved tables and gains). A resume calls
  ``RunFolder.verify_settings()``: a settings file edited since the run began is refused, naming the keys that
  changed.
- **No debris.** If the block fails before ``begin`` (a refusal, a signal), every entry it created is removed,
  and the folder too if the run created it: a refused run leaves no trace and never blocks a later one.
"""

from __future__ import annotations

import errno
import fcntl
import json
import os
import shutil
import socket
import stat
import time
import tomllib
from contextlib import contextmanager
from pathlib import Path
from typing import Any, Iterator, Optional, Sequence

from .digests import file_sha256

LOCK_NAME = ".lock"
MANIFEST_NAME = "run.json"
MANIFEST_FORMAT = 1
MAX_MANIFEST_BYTES = 4 << 20
LEGACY_MARKERS = {"elppc tune": "tune_table.json", "elppc sweep": "sweep_table.json",
                  "elppc falsify": "falsify_table.json"}
"""The settings file by which a run folder of an elppc older than 0.3.0 (no manifest) is recognised."""


class FolderInUse(ValueError):
    """The run folder is locked by another live run."""


def _short(path: Path | str, limit: int = 100) -> str:
    text = str(path)
    return text if len(text) <= limit else f"{text[:limit // 2]}...{text[-limit // 2:]} ({len(text)} characters)"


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
    if str(path) in ("", "."):
        raise ValueError(f"{flag} = {str(path)!r}: names no run folder (the current folder is not one); name a new "
                         f"or empty folder, or a run folder of this command")
    try:
        if path.is_symlink() and not path.exists():
            raise ValueError(f"{flag} = {_short(path)}: a symbolic link to nothing; name a folder")
        if path.exists() and not path.is_dir():
            raise ValueError(f"{flag} = {_short(path)}: exists and is not a folder; name a folder (new or a run's)")
        if path.is_dir():
            return False
        path.mkdir(parents=True)
    except FileExistsError:
        return False
    except OSError as err:
        raise ValueError(f"{flag} = {_short(path)}: cannot create the folder ({err.strerror}); name a writable "
                         f"folder") from None
    return True


def refuse_links(folder: Path, flag: str) -> None:
    """ValueError naming ``flag`` and the entry if anything inside ``folder`` (at any depth) is a symbolic link
    (the files of a run folder are never followed through links) or neither a file nor a folder (a FIFO or a
    device would block the reader)."""
    for root, dirs, files in os.walk(folder, followlinks=False):
        for name in dirs + files:
            entry = Path(root) / name
            mode = entry.lstat().st_mode
            what = "a symbolic link" if stat.S_ISLNK(mode) else None if stat.S_ISREG(mode) or stat.S_ISDIR(mode) \
                else "not a regular file (a FIFO, socket or device)"
            if what is not None:
                raise ValueError(f"{flag} = {_short(folder)}: {_short(entry.relative_to(folder))} is {what}; the "
                                 f"files of a run folder are never followed through links or read from pipes: "
                                 f"remove it or name another folder")


def read_manifest(folder: Path) -> Optional[dict]:
    """The folder's manifest (``run.json``) as a dict, or None if it has none or it is unreadable."""
    path = folder / MANIFEST_NAME
    try:
        fd = os.open(path, os.O_RDONLY | os.O_NOFOLLOW | os.O_NONBLOCK)
    except OSError:
        return None
    try:
        info = os.fstat(fd)
        if not stat.S_ISREG(info.st_mode) or info.st_size > MAX_MANIFEST_BYTES:
            return None
        with os.fdopen(fd, "rb") as fh:
            fd = -1
            data = json.loads(fh.read().decode())
    except (OSError, ValueError, UnicodeDecodeError, RecursionError):
        return None
    finally:
        if fd >= 0:
            os.close(fd)
    return data if isinstance(data, dict) and isinstance(data.get("command"), str) else None


def _ownership(folder: Path, flag: str, command: str, resume: bool) -> None:
    """ValueError naming ``flag`` unless ``folder`` (an existing folder) may hold a run of ``command``: empty (not
    for a resume), or holding that command's manifest."""
    entries = sorted(e.name for e in folder.iterdir() if e.name != LOCK_NAME)
    manifest = read_manifest(folder)
    if manifest is not None and manifest["command"] == command:
        return
    what = f"an {command} run folder"
    if manifest is not None:
        raise ValueError(f"{flag} = {_short(folder)}: holds an {manifest['command']} run, not {what}; name "
                         f"another folder")
    legacy = LEGACY_MARKERS.get(command)
    if legacy is not None and legacy in entries:
        raise ValueError(f"{flag} = {_short(folder)}: a run folder of an elppc older than 0.3.0 (no "
                         f"{MANIFEST_NAME}): its settings cannot be verified, so it is not resumed or reused; start "
                         f"afresh with another --out")
    if resume:
        raise ValueError(f"{flag} = {_short(folder)}: not {what} (no {MANIFEST_NAME} of {command} there)")
    if entries:
        shown = ", ".join(entries[:3]) + (f" and {len(entries) - 3} more" if len(entries) > 3 else "")
        raise ValueError(f"{flag} = {_short(folder)}: holds files that are not {what} ({shown}); nothing was "
                         f"touched: name a new or empty folder")


def acquire(folder: Path, flag: str, command: str) -> int:
    """Take the lock of ``folder`` (an existing folder); returns the open descriptor that holds it. FolderInUse
    naming the holder if a live run holds it; ValueError naming ``flag`` if the folder is not writable or the lock
    file is a link."""
    path = folder / LOCK_NAME
    for _ in range(10):     # retried only if the file was replaced between open and flock
        try:
            fd = os.open(path, os.O_RDWR | os.O_CREAT | os.O_NOFOLLOW | os.O_NONBLOCK, 0o644)
        except OSError as err:
            if err.errno == errno.ELOOP:
                raise ValueError(f"{flag} = {_short(folder)}: its {LOCK_NAME} is a symbolic link; the files of a run "
                                 f"folder are never followed through links: remove it") from None
            raise ValueError(f"{flag} = {_short(folder)}: cannot write into the folder ({err.strerror}); name a "
                             f"writable folder") from None
        if not stat.S_ISREG(os.fstat(fd).st_mode):
            os.close(fd)
            raise ValueError(f"{flag} = {_short(folder)}: its {LOCK_NAME} is not a regular file; remove it")
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError as err:
            if err.errno in (errno.EWOULDBLOCK, errno.EAGAIN, errno.EACCES):
                os.close(fd)
                raise FolderInUse(f"{flag} = {_short(folder)}: in use by another run ({_holder_text(path)}); wait "
                                  f"for it to end or use another {flag}") from None
            if os.fstat(fd).st_size and not _stale_without_flock(path):   # no flock here: pid and host decide
                os.close(fd)
                raise FolderInUse(f"{flag} = {_short(folder)}: in use by another run ({_holder_text(path)}); if "
                                  f"that run is gone, delete {path}") from None
        try:
            same = os.fstat(fd).st_ino == os.lstat(path).st_ino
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
    raise FolderInUse(f"{flag} = {_short(folder)}: its lock file {path} keeps changing; is another run starting "
                      f"there?")


def release(folder: Path, fd: int) -> None:
    """Remove the lock file (while still holding it) and drop the lock."""
    try:
        os.unlink(folder / LOCK_NAME)
    except FileNotFoundError:
        pass
    os.close(fd)


def _parsed(name: str, text: str) -> Any:
    """A settings file's content as data (JSON or TOML by its suffix), or the text itself if it does not parse."""
    try:
        return json.loads(text) if name.endswith(".json") else tomllib.loads(text)
    except (ValueError, RecursionError):
        return text


def _flat(value: Any, prefix: str = "") -> dict[str, Any]:
    if isinstance(value, dict):
        return {k: v for key, item in value.items() for k, v in _flat(item, f"{prefix}{key}.").items()} or \
            {prefix.rstrip("."): {}}
    return {prefix.rstrip("."): value}


def changed_keys(name: str, old: str, new: str) -> list[str]:
    """The dotted keys whose values differ between two versions of the settings file ``name`` (as ``key: old ->
    new``), or ['its content'] where one of them does not parse."""
    a, b = _parsed(name, old), _parsed(name, new)
    if not isinstance(a, dict) or not isinstance(b, dict):
        return ["its content"]
    fa, fb = _flat(a), _flat(b)
    keys = sorted((k for k in fa.keys() | fb.keys() if fa.get(k, "(absent)") != fb.get(k, "(absent)")),
                  key=lambda k: (k not in fa or k not in fb, k))        # values that changed, then keys added or gone
    return [f"{k}: {json.dumps(fa.get(k, '(absent)'))[:40]} -> {json.dumps(fb.get(k, '(absent)'))[:40]}"
            for k in keys] or ["its formatting"]


class RunFolder:
    """A run folder taken by ``run_folder``: ``path``, the ``flag`` that named it, the ``command`` that owns it,
    and whether the run has begun (``begin``)."""

    def __init__(self, path: Path, flag: str, command: str, writer: bool = True):
        self.path, self.flag, self.command, self.writer = path, flag, command, writer
        self.begun = read_manifest(path) is not None if writer else True

    def begin(self, settings: Sequence[str] = (), replace_previous: bool = False) -> None:
        """Mark the folder as holding a run of its command: the manifest, with the SHA-256 and text of each named
        settings file (names relative to the folder, written before this call). Call it once every check has
        passed, before the first result is written. ``replace_previous`` (a command without resume, run again
        in its own folder): the previous run's files are removed first, so that the folder holds one run."""
        if not self.writer:
            return
        if replace_previous and self.begun:
            _remove_except(self.path, set(settings), created=False)
        from elppc_jax import __version__

        from .outputs import write_atomic

        saved = {}
        for name in settings:
            path = self.path / name
            saved[name] = {"sha256": file_sha256(path), "text": path.read_text()}
        manifest = {"command": self.command, "format": MANIFEST_FORMAT, "elppc": __version__,
                    "began": time.strftime("%Y-%m-%d %H:%M:%S"), "settings": saved}
        write_atomic(self.path / MANIFEST_NAME, json.dumps(manifest, indent=1))
        self.begun = True

    def verify_settings(self) -> None:
        """ValueError naming ``flag``, the file and what changed, if a settings file recorded by ``begin`` was
        edited, replaced or removed since (a resume continues a run only under its own settings)."""
        manifest = read_manifest(self.path)
        saved = manifest.get("settings") if manifest is not None else None
        if not isinstance(saved, dict):
            raise ValueError(f"{self.flag} = {_short(self.path)}: {MANIFEST_NAME} is damaged (no settings record); "
                             f"start afresh with another --out")
        for name, record in saved.items():
            path = self.path / name
            try:
                same = file_sha256(path) == record["sha256"]
                text = path.read_text()
            except (OSError, UnicodeDecodeError, TypeError, KeyError):
                raise ValueError(f"{self.flag} = {_short(self.path)}: {name} (a setting of the run) is missing or "
                                 f"unreadable; restore it or start afresh with another --out") from None
            if not same:
                changes = changed_keys(name, str(record.get("text", "")), text)
                shown = "; ".join(changes[:3]) + (f" and {len(changes) - 3} more" if len(changes) > 3 else "")
                raise ValueError(f"{self.flag} = {_short(self.path)}: {name} changed since the run began ({shown}); "
                                 f"a run resumes only under its own settings: restore the file, or start a new run "
                                 f"with the new settings in another --out")


def _remove_except(folder: Path, keep: set[str], created: bool) -> None:
    """Remove every entry of ``folder`` but those named in ``keep`` and the lock (what a run that never began
    added, or the previous run's files), and the folder itself if the run ``created`` it and it is empty."""
    if not folder.is_dir() or folder.is_symlink():
        return
    for entry in folder.iterdir():
        if entry.name in keep or entry.name == LOCK_NAME:
            continue
        if entry.is_dir() and not entry.is_symlink():
            shutil.rmtree(entry, ignore_errors=True)
        else:
            entry.unlink(missing_ok=True)
    if created and not any(folder.iterdir()):
        folder.rmdir()


@contextmanager
def run_folder(path: Path, flag: str, command: str, resume: bool = False,
               writer: bool = True) -> Iterator[RunFolder]:
    """``path`` checked (whose folder, no links), created and locked for the block; ``resume``: it must hold a
    run of ``command``. ``writer`` False (a process of a multi-host sweep that writes nothing): nothing is
    checked, created or locked. If the block fails before ``RunFolder.begin``, what it added is removed."""
    if not writer:
        yield RunFolder(path, flag, command, writer=False)
        return
    created = _make_folder(path, flag)
    try:
        before = {e.name for e in path.iterdir()}     # never removed, whatever happens
    except OSError as err:
        raise ValueError(f"{flag} = {_short(path)}: cannot read the folder ({err.strerror})") from None
    fd: Optional[int] = None
    folder: Optional[RunFolder] = None
    try:
        fd = acquire(path, flag, command)
        _ownership(path, flag, command, resume)
        refuse_links(path, flag)
        folder = RunFolder(path, flag, command)       # its manifest read under the lock
        yield folder
    except BaseException:
        if fd is not None:
            release(path, fd)
            fd = None
        if folder is None or not folder.begun:
            _remove_except(path, before, created)
        raise
    finally:
        if fd is not None:
            release(path, fd)
