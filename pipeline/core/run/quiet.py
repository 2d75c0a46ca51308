"""Keep Blender's own console noise out of the user's terminal; ``--verbose`` shows it.

Blender's C code prints below Python, straight to file descriptors 1 and 2, so replacing
``sys.stdout`` cannot filter it: a Blender program prints a ``Fra:`` status line per render
step (188 of them for two quick images), and the 5.0 ``bpy`` module prints its GPU-library
probes (``cycles | WARNING CUEW initialization failed: Error opening the library``, the same
for HIPEW) on a machine without those drivers. :class:`blender_quiet` points descriptors 1
and 2 at temporary files around the calls that print them (a render, the GPU probe), then
writes back every line that is not known noise (:data:`NOISE`) to the descriptor it came
from, so Blender's errors and any warning not listed here still reach the user.

What it cannot reach: what a Blender program prints before and after the script runs
(``Blender 4.3.2``, ``Blender quit``, ``could not get a list of mounted file-systems``);
Blender's own ``-q`` / ``--quiet`` flag drops those (``blender -q -b --python ...``).

Standard library only, so the core stays importable without ``bpy``; the C library's buffers
are flushed through ``ctypes`` (glibc, macOS' libSystem, Windows' UCRT), best effort.
"""

from __future__ import annotations

import ctypes
import os
import re
import sys
import tempfile

__all__ = ["NOISE", "is_noise", "set_verbose", "verbose", "blender_quiet"]

NOISE = (
    re.compile(r"^Fra:\d+ "),  # a Blender program's per-frame render status line
    re.compile(r"\b(CUEW|HIPEW|HIPRTEW|ONEAPI|OPTIX)\b.*\binitialization failed"),  # GPU-library probes
)

_STATE = {"verbose": False, "depth": 0, "libc": None}


def is_noise(line: str) -> bool:
    """Whether ``line`` is Blender output that tells a user nothing (:data:`NOISE`)."""
    return any(p.search(line) for p in NOISE)


def set_verbose(on: bool) -> None:
    """Show Blender's own output as it comes (``--verbose``) instead of filtering it."""
    _STATE["verbose"] = bool(on)


def verbose() -> bool:
    return _STATE["verbose"]


def _flush_c_stdio() -> None:
    """Flush the C library's ``stdout``/``stderr`` buffers (what Blender's ``printf`` wrote)."""
    if _STATE["libc"] is None:
        try:
            _STATE["libc"] = ctypes.CDLL("ucrtbase") if os.name == "nt" else ctypes.CDLL(None)
        except OSError:
            _STATE["libc"] = False
    if _STATE["libc"]:
        _STATE["libc"].fflush(None)


def _flush_all() -> None:
    for stream in (sys.stdout, sys.stderr):
        try:
            stream.flush()
        except (AttributeError, ValueError, OSError):  # replaced by None, or closed
            pass
    _flush_c_stdio()


class blender_quiet:
    """``with blender_quiet(): bpy.ops.render.render(...)``: Blender's noise dropped, the rest kept.

    Descriptors 1 and 2 are each pointed at a temporary file for the block (a file, not a
    pipe, so a chatty render cannot fill a pipe nobody reads), then put back, and the lines
    that are not :data:`NOISE` are written to the descriptor they came from, in order per
    descriptor. Does nothing when :func:`verbose`, inside another ``blender_quiet``, or where
    the descriptors cannot be duplicated.
    """

    def __enter__(self):
        self.saved = []
        if _STATE["verbose"] or _STATE["depth"]:
            return self
        _flush_all()
        try:
            for fd in (1, 2):
                capture = tempfile.TemporaryFile()
                self.saved.append((fd, os.dup(fd), capture))
                os.dup2(capture.fileno(), fd)
        except OSError:  # no such descriptor (a daemon's closed stdout): leave them alone
            self._restore()
            return self
        _STATE["depth"] += 1
        return self

    def _restore(self) -> list:
        captured = []
        for fd, saved, capture in self.saved:
            os.dup2(saved, fd)
            os.close(saved)
            captured.append((fd, capture))
        self.saved = []
        return captured

    def __exit__(self, *exc):
        if not self.saved:
            return False
        _flush_all()
        _STATE["depth"] -= 1
        for fd, capture in self._restore():
            capture.seek(0)
            kept = [line for line in capture.read().decode("utf-8", "replace").splitlines(keepends=True)
                    if not is_noise(line)]
            capture.close()
            data = "".join(kept).encode("utf-8")
            while data:
                data = data[os.write(fd, data):]
        return False
