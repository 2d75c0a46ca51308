"""A small reader for the OpenEXR files Blender writes: scanline, single- or multi-part,
uncompressed, ZIPS or ZIP, half/float/uint channels.

The OpenEXR Python module cannot be loaded inside every Blender (a distribution build
links its own OpenEXR library and the wheel's symbols clash with it, crashing Blender),
so the render passes are decoded here with numpy and zlib alone.
"""

from __future__ import annotations

import struct
import zlib

import numpy as np

__all__ = ["read_exr", "ExrError"]

_MAGIC = 20000630
_DTYPES = {0: np.dtype("<u4"), 1: np.dtype("<f2"), 2: np.dtype("<f4")}
_LINES = {0: 1, 2: 1, 3: 16}  # compression -> scanlines per chunk (NONE, ZIPS, ZIP)


class ExrError(ValueError):
    """The file is not an EXR this reader handles; the message says why."""


def _cstr(buf: bytes, pos: int) -> tuple[str, int]:
    end = buf.index(b"\0", pos)
    return buf[pos:end].decode("latin-1"), end + 1


def _header(buf: bytes, pos: int) -> tuple[dict, int]:
    attrs = {}
    while buf[pos] != 0:
        name, pos = _cstr(buf, pos)
        kind, pos = _cstr(buf, pos)
        (size,) = struct.unpack_from("<i", buf, pos)
        pos += 4
        value = buf[pos:pos + size]
        pos += size
        if kind == "chlist":
            chans, p = [], 0
            while value[p] != 0:
                cname, p = _cstr(value, p)
                ptype = struct.unpack_from("<i", value, p)[0]
                xs, ys = struct.unpack_from("<ii", value, p + 8)
                if (xs, ys) != (1, 1):
                    raise ExrError(f"channel {cname!r} is subsampled, which this reader does not handle")
                chans.append((cname, ptype))
                p += 16
            attrs[name] = chans
        elif kind == "box2i":
            attrs[name] = struct.unpack("<iiii", value)
        elif kind == "compression":
            attrs[name] = value[0]
        elif kind == "int":
            attrs[name] = struct.unpack("<i", value)[0]
        elif kind == "string":
            attrs[name] = value.decode("latin-1")
        else:
            attrs[name] = value
    return attrs, pos + 1


def _unzip(data: bytes, expected: int) -> bytes:
    raw = np.frombuffer(zlib.decompress(data), np.uint8)
    if raw.size != expected:
        raise ExrError(f"ZIP chunk holds {raw.size} bytes, expected {expected}")
    # Undo OpenEXR's delta predictor, then its split of even and odd bytes.
    t = (np.cumsum(np.concatenate([[raw[0]], (raw[1:].astype(np.int64) - 128)])) & 0xFF).astype(np.uint8)
    out = np.empty_like(t)
    half = (t.size + 1) // 2
    out[0::2] = t[:half]
    out[1::2] = t[half:]
    return out.tobytes()


def _uncompressed_rows(buf: bytes, h: dict, offsets, chans, multipart: bool, row_bytes: int):
    """All channels of an uncompressed part in one numpy view, or None if its layout is not
    the plain one (one scanline per chunk, chunks back to back in row order).

    Blender writes its temporary pass files this way; reading them row by row and channel
    by channel costs more than the annotation render itself at 20+ AOV channels.
    """
    x0, y0, x1, y1 = h["dataWindow"]
    width, height = x1 - x0 + 1, y1 - y0 + 1
    head = 12 if multipart else 8
    stride = head + row_bytes
    if h.get("compression", 0) != 0 or len(offsets) != height or not chans:
        return None
    first = offsets[0]
    if any(off != first + i * stride for i, off in enumerate(offsets)) or first + height * stride > len(buf):
        return None
    fields = [("part", "<i4")] if multipart else []
    fields += [("y", "<i4"), ("size", "<i4")]
    fields += [(f"c{i}", _DTYPES[t], (width,)) for i, (_, t) in enumerate(chans)]
    rows = np.frombuffer(buf, np.dtype(fields), height, first)
    if not (np.array_equal(rows["y"], np.arange(y0, y1 + 1)) and (rows["size"] == row_bytes).all()):
        return None
    out = {}
    for i, (name, _) in enumerate(chans):
        a = rows[f"c{i}"]
        out[name] = a.astype(np.float32) if a.dtype == np.float16 else a.copy()
    return out


def read_exr(path: str) -> dict:
    """{channel name: (H, W) array} of every channel in every part, row 0 at the top.

    Multi-part files (Blender 5 writes a part per pass) and single-part files (every pass
    as channels like ``ViewLayer.Depth.Z``) give the same full channel names.
    """
    with open(path, "rb") as fh:
        buf = fh.read()
    if len(buf) < 8 or struct.unpack_from("<i", buf, 0)[0] != _MAGIC:
        raise ExrError(f"{path}: not an OpenEXR file")
    flags = struct.unpack_from("<i", buf, 4)[0]
    if flags & 0x200 or flags & 0x800:
        raise ExrError(f"{path}: tiled or deep EXR files are not supported")
    multipart = bool(flags & 0x1000)
    pos, headers = 8, []
    while True:
        h, pos = _header(buf, pos)
        headers.append(h)
        if not multipart or buf[pos] == 0:
            break
    if multipart:
        pos += 1
    parts = []
    for h in headers:
        x0, y0, x1, y1 = h["dataWindow"]
        comp = h.get("compression", 0)
        if comp not in _LINES:
            raise ExrError(f"{path}: compression {comp} is not supported (use NONE, ZIPS or ZIP)")
        n_chunks = h.get("chunkCount", -(-(y1 - y0 + 1) // _LINES[comp]))
        offsets = struct.unpack_from(f"<{n_chunks}Q", buf, pos)
        pos += 8 * n_chunks
        parts.append((h, offsets))

    out = {}
    for h, offsets in parts:
        x0, y0, x1, y1 = h["dataWindow"]
        width, height = x1 - x0 + 1, y1 - y0 + 1
        chans = sorted(h["channels"])
        comp, lines = h.get("compression", 0), _LINES[h.get("compression", 0)]
        row_bytes = sum(width * _DTYPES[t].itemsize for _, t in chans)
        fast = _uncompressed_rows(buf, h, offsets, chans, multipart, row_bytes)
        if fast is not None:
            out.update(fast)
            continue
        arrays = {name: np.zeros((height, width), _DTYPES[t]) for name, t in chans}
        for off in offsets:
            p = off + (4 if multipart else 0)
            y, size = struct.unpack_from("<ii", buf, p)
            data = buf[p + 8:p + 8 + size]
            n = min(lines, y1 - y + 1)
            if comp != 0 and size < n * row_bytes:
                data = _unzip(data, n * row_bytes)
            q = 0
            for r in range(n):
                for name, t in chans:
                    dt = _DTYPES[t]
                    arrays[name][y - y0 + r] = np.frombuffer(data, dt, width, q)
                    q += width * dt.itemsize
        for name, a in arrays.items():
            out[name] = a.astype(np.float32) if a.dtype == np.float16 else a
    return out
