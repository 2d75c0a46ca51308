"""One process per dataset folder: an flock on ``DIR/.amodal-lock``, released by the kernel
when the process ends (a SIGKILLed run leaves no stale lock).

Writers hold the folder with :func:`hold_folder`; readers that must not read a folder in
the making (the converters) ask :func:`folder_holder` without taking the lock.
"""

from __future__ import annotations

import errno
import json
import os
import socket
import sys
import time
from contextlib import contextmanager

from ..config.config import ConfigError
from .layout import LOCK_NAME

try:  # POSIX: flock, released by the kernel when the process ends
    import fcntl

    def _try_lock(fd: int) -> None:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
except ImportError:  # Windows: a byte-range lock, also released with the process
    fcntl = None
    import msvcrt

    def _try_lock(fd: int) -> None:
        os.lseek(fd, 0, os.SEEK_SET)
        msvcrt.locking(fd, msvcrt.LK_NBLCK, 1)

__all__ = ["LOCK_NAME", "FolderBusy", "hold_folder", "folder_holder"]


class FolderBusy(ConfigError):
    """Another process holds the output folder; the message says which (pid, host, start time)."""


_HELD: dict = {}  # realpath -> [fd, depth]: re-entrant within one process


def _holder(path: str) -> str:
    try:
        with open(path) as fh:
            h = json.loads(fh.read() or "{}")
        return f"pid {h.get('pid')} on {h.get('host')}, started {h.get('started')}: {h.get('command', '')}".rstrip(": ")
    except (OSError, ValueError, AttributeError):
        return "a process that has not written its name yet"


def folder_holder(folder: str) -> str | None:
    """Who holds ``folder`` now ("pid P on HOST, started T: COMMAND"), or None when no run does.

    A read-only probe: it takes a shared lock for an instant and never creates the lock
    file. Without flock (Windows) the writer's byte-range lock cannot be probed read-only,
    so it answers None.
    """
    if fcntl is None:
        return None
    path = os.path.join(folder, LOCK_NAME)
    try:
        fd = os.open(path, os.O_RDONLY)
    except OSError:
        return None
    try:
        fcntl.flock(fd, fcntl.LOCK_SH | fcntl.LOCK_NB)
    except OSError:
        return _holder(path)
    finally:
        os.close(fd)
    return None


def _acquire(folder: str) -> int:
    path = os.path.join(folder, LOCK_NAME)
    while True:
        try:
            fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o666)
        except OSError as exc:
            raise ConfigError(f"{folder}: cannot write into the output folder ({exc.strerror or exc})") from None
        try:
            _try_lock(fd)
        except OSError as exc:
            os.close(fd)
            if exc.errno in (errno.EWOULDBLOCK, errno.EAGAIN, errno.EACCES):
                raise FolderBusy(f"{folder}: in use by another run ({_holder(path)}); wait for it to finish "
                                 f"or use another --out") from None
            raise ConfigError(f"{folder}: cannot lock the output folder ({exc.strerror or exc})") from None
        try:  # the holder before us may have removed the file we opened: lock the one on disk
            same = os.path.samestat(os.fstat(fd), os.stat(path))
        except FileNotFoundError:
            same = False
        if same:
            return fd
        os.close(fd)


@contextmanager
def hold_folder(folder: str):
    """Hold ``folder`` for this process (an ``flock`` on ``folder/.amodal-lock``; it dies with the process).

    Creates the folder if needed and removes it again on the way out if it was created
    here and nothing but the lock went into it, so a refused run leaves nothing behind.

    Raises:
        FolderBusy: another process holds it (exit 2).
        ConfigError: ``folder`` is empty, a file, or cannot be created or written.
    """
    if not folder:
        raise ConfigError("the output folder is an empty path")
    if os.path.exists(folder) and not os.path.isdir(folder):
        raise ConfigError(f"{folder}: is a file, not a dataset folder")
    real = os.path.realpath(folder)
    if real in _HELD:
        _HELD[real][1] += 1
        try:
            yield
        finally:
            _HELD[real][1] -= 1
        return
    created = not os.path.exists(folder)
    try:
        os.makedirs(folder, exist_ok=True)
    except OSError as exc:
        raise ConfigError(f"{folder}: cannot create the output folder ({exc.strerror or exc})") from None
    try:
        fd = _acquire(folder)
    except ConfigError:
        if created:
            _remove_if_empty(folder)
        raise
    info = {"pid": os.getpid(), "host": socket.gethostname(),
            "started": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()), "command": " ".join(sys.argv)[:300]}
    os.ftruncate(fd, 0)
    os.write(fd, (json.dumps(info) + "\n").encode())
    _HELD[real] = [fd, 1]
    try:
        yield
    finally:
        del _HELD[real]
        try:
            os.unlink(os.path.join(folder, LOCK_NAME))  # while still locked: the next run makes a fresh one
        except OSError:
            pass
        os.close(fd)
        if created:
            _remove_if_empty(folder)


def _remove_if_empty(folder: str) -> None:
    try:
        os.rmdir(folder)
    except OSError:
        pass
