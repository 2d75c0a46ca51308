"""File I/O every writer and reader of the project shares: strict JSON, atomic writes, hashes,
checked image decoding.

``read_json`` is strict (NaN and Infinity are not JSON) and names the file in its error;
``read_image_checked`` is the checkers' one door to an image file (it decodes, has the mode
and the size its record says, or says why not);
``atomic_write`` lets readers see the old file or the whole new one, never a part, so a
run killed at any moment leaves no half-written file under a real name. The renderer,
merge, the converters and the trainer's reports all write through it.
"""

from __future__ import annotations

import errno
import hashlib
import json
import os
import secrets

import numpy as np

__all__ = ["TMP_PREFIX", "read_json", "atomic_write", "write_json", "sha256_file", "read_image_checked",
           "U16_MODES"]

# PIL's modes of a 16-bit single-channel PNG (depth images).
U16_MODES = ("I;16", "I;16B", "I;16L", "I")
# Name prefix of atomic_write's temporaries: a killed run's leftovers are recognised by it.
TMP_PREFIX = ".tmp-"


def _no_constant(name):
    raise ValueError(f"{name} is not a JSON number")


def read_json(path: str):
    """Parse a JSON file strictly (no NaN or Infinity); ValueError naming the file and the reason."""
    try:
        with open(path, "rb") as fh:
            raw = fh.read()
    except OSError as exc:
        raise ValueError(f"{path}: cannot be read ({exc.strerror or exc})") from None
    try:
        return json.loads(raw.decode("utf-8"), parse_constant=_no_constant)
    except UnicodeDecodeError as exc:
        raise ValueError(f"{path}: not UTF-8 text (byte {exc.start})") from None
    except (ValueError, RecursionError) as exc:
        raise ValueError(f"{path}: cannot be read as JSON ({exc})") from None


def atomic_write(path: str, data: bytes) -> None:
    """Write ``data`` to ``path`` so that readers see the old file or the whole new one.

    The temporary is created with mode 0o666 through the process umask, as ``open()``
    would (no umask change: that is process-wide and races other threads, inside Blender too).
    """
    folder = os.path.dirname(path) or "."
    os.makedirs(folder, exist_ok=True)
    while True:
        tmp = os.path.join(folder, f"{TMP_PREFIX}{secrets.token_hex(6)}-{os.path.basename(path)[:60]}")
        try:
            fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL | getattr(os, "O_CLOEXEC", 0), 0o666)
            break
        except FileExistsError:
            continue
    try:
        with os.fdopen(fd, "wb") as fh:
            fh.write(data)
            fh.flush()
            os.fsync(fh.fileno())
        try:
            os.replace(tmp, path)
        except IsADirectoryError:  # its own message names the temporary, which the reader never sees
            raise IsADirectoryError(errno.EISDIR, "is a folder, not a file", path) from None
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def write_json(path: str, obj) -> None:
    """``obj`` as compact JSON; NaN and infinities are refused (ValueError): they are not JSON."""
    atomic_write(path, (json.dumps(obj, separators=(",", ":"), allow_nan=False) + "\n").encode())


def sha256_file(path: str) -> str:
    """Hex SHA-256 of a file's bytes."""
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for chunk in iter(lambda: fh.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def read_image_checked(path: str, rel: str, modes: tuple, what: str, size: tuple | None = None,
                       pixels: bool = False) -> tuple:
    """Decode the image at ``path`` whole: (problems, size, pixels).

    Args:
        rel: the name the problems give it (its path in the dataset).
        modes: the PIL modes it may have; ``what`` names them in the problem ("an 8-bit RGB image").
        size: (width, height) it must have, or None.
        pixels: also return its pixels as an array.

    Returns:
        problems: ["<rel>: ..."] (does not decode; wrong mode; wrong size), empty when it is as expected;
        size: its (width, height), None where it does not decode; pixels: the array, or None.
    """
    from PIL import Image

    try:
        with Image.open(path) as pic:
            pic.load()
            got, mode = pic.size, pic.mode
            arr = np.array(pic) if pixels else None
    except Exception as exc:  # PIL raises many kinds for damaged files
        return [f"{rel}: does not decode as an image ({type(exc).__name__}: {exc})"], None, None
    problems = [] if mode in modes else [f"{rel}: is a {mode} image, expected {what}"]
    if size is not None and got != tuple(size):
        problems.append(f"{rel}: is {got[0]}x{got[1]} px, its image entry says {size[0]}x{size[1]}")
    return problems, got, arr
