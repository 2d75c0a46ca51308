"""A calibrated camera as robot cells store it: OpenCV FileStorage (YAML or JSON) or ROS camera_info.

Read files (all three checked against what their own writers produce, ``tests/core/test_calibration.py``):

- OpenCV's ``cv::FileStorage`` from ``calibrateCamera`` (the calibration sample's output):
  ``%YAML:1.0``, ``image_width``, ``image_height``, ``camera_matrix: !!opencv-matrix`` with
  ``rows``, ``cols``, ``dt``, ``data``, and ``distortion_coefficients`` (also spelt
  ``cameraMatrix`` / ``dist_coeffs`` / ``distCoeffs`` / ``D``); the JSON form writes the same
  matrices as ``{"type_id": "opencv-matrix", ...}``.
- ROS ``camera_info`` YAML (``camera_calibration_parsers``): ``image_width``, ``image_height``,
  ``camera_matrix: {rows, cols, data}``, ``distortion_model`` (plumb_bob: 5 coefficients,
  rational_polynomial: 8), ``distortion_coefficients: {rows, cols, data}``; ROS 2 message dumps
  (``k``, ``d``, ``width``, ``height``) too.

OpenCV's YAML is not plain YAML (its ``%YAML:1.0`` directive and ``!!opencv-matrix`` tags
stop a YAML 1.1 loader), so this module reads the small block-mapping subset both writers
use itself: no YAML package, no OpenCV at run time. Every problem is one
:class:`ConfigError` naming the file and what is wrong.
"""

from __future__ import annotations

import functools
import json
import os
import re
from dataclasses import dataclass

import numpy as np

from ..camera.geometry import DIST_LENGTHS, has_distortion
from .strict_toml import ConfigError

__all__ = ["Calibration", "load_calibration", "parse_calibration_text"]

_K_KEYS = ("camera_matrix", "cameraMatrix", "K", "k", "intrinsic_matrix", "intrinsics")
_D_KEYS = ("distortion_coefficients", "dist_coeffs", "distCoeffs", "distortion", "D", "d")
_W_KEYS = ("image_width", "width", "imageWidth")
_H_KEYS = ("image_height", "height", "imageHeight")
_ROS_MODELS = {"plumb_bob": (5,), "rational_polynomial": (8,)}


@dataclass(frozen=True)
class Calibration:
    """A camera's intrinsics as the file gives them.

    Attributes:
        K: 3x3 rows, pixels (pixel centres on integers, as OpenCV's).
        dist: OpenCV distortion coefficients ``(k1, k2, p1, p2[, k3[, k4, k5, k6[, s1..s4]]])``; () for none.
        width, height: image size, px.
        model: ``plumb_bob``, ``rational_polynomial``, ``thin_prism`` or ``none``.
        path: the file read, absolute.
    """

    K: tuple
    dist: tuple
    width: int
    height: int
    model: str
    path: str

    @property
    def K_matrix(self) -> np.ndarray:
        return np.array(self.K, float)


def _scalar(text: str):
    t = text.strip()
    if not t:
        return None
    if t[0] in "\"'" and t[-1] == t[0] and len(t) >= 2:
        return t[1:-1]
    low = t.lower()
    if low in ("true", "false"):
        return low == "true"
    if low in (".nan", "nan"):
        return float("nan")
    if low in (".inf", "+.inf", "inf"):
        return float("inf")
    if low in ("-.inf", "-inf"):
        return float("-inf")
    try:
        return int(t)
    except ValueError:
        pass
    try:
        return float(t)
    except ValueError:
        return t


def _split_flow(body: str) -> list:
    """Items of a flow sequence's body (nested brackets kept together)."""
    items, depth, cur = [], 0, ""
    for ch in body:
        if ch in "[{":
            depth += 1
        elif ch in "]}":
            depth -= 1
        if ch == "," and depth == 0:
            items.append(cur)
            cur = ""
        else:
            cur += ch
    if cur.strip():
        items.append(cur)
    return items


def _value(text: str):
    t = re.sub(r"^!!?[\w.:-]+\s*", "", text.strip())  # tags: !!opencv-matrix, !<...>
    if t.startswith("[") and t.endswith("]"):
        return [_value(item) for item in _split_flow(t[1:-1])]
    if t.startswith("{") and t.endswith("}"):
        out = {}
        for item in _split_flow(t[1:-1]):
            k, _, v = item.partition(":")
            out[k.strip().strip("\"'")] = _value(v)
        return out
    return _scalar(t)


def _strip_comment(line: str) -> str:
    quote = None
    for i, ch in enumerate(line):
        if ch in "\"'":
            quote = None if quote == ch else (ch if quote is None else quote)
        elif ch == "#" and quote is None and (i == 0 or line[i - 1] in " \t"):
            return line[:i]
    return line


def _logical_lines(text: str) -> list:
    """(indent, content) per logical line: comments, directives and document markers dropped,
    a flow sequence that spans lines joined into one."""
    out, pending, depth = [], None, 0
    for raw in text.splitlines():
        line = _strip_comment(raw.rstrip())
        if not line.strip() or line.startswith("%") or line.strip() in ("---", "..."):
            continue
        if pending is not None:
            pending = (pending[0], pending[1] + " " + line.strip())
        else:
            pending = (len(line) - len(line.lstrip(" ")), line.strip())
        depth = pending[1].count("[") + pending[1].count("{") - pending[1].count("]") - pending[1].count("}")
        if depth <= 0:
            out.append(pending)
            pending = None
    if pending is not None:
        raise ValueError(f"a bracket opened in {pending[1][:40]!r} is never closed")
    return out


def _parse_block(lines: list, i: int, indent: int):
    """Parse the mapping or sequence whose lines start at ``lines[i]`` with ``indent``; (value, next i)."""
    if lines[i][1].startswith("- ") or lines[i][1] == "-":
        seq = []
        while i < len(lines) and lines[i][0] == indent and (lines[i][1].startswith("- ") or lines[i][1] == "-"):
            rest = lines[i][1][1:].strip()
            if not rest:
                if i + 1 < len(lines) and lines[i + 1][0] > indent:
                    val, i = _parse_block(lines, i + 1, lines[i + 1][0])
                else:
                    val, i = None, i + 1
                seq.append(val)
            elif re.match(r"^[^\[{\"'][^:]*:(\s|$)", rest):  # "- key: value" opens a mapping
                sub = [(indent + 2, rest)]
                j = i + 1
                while j < len(lines) and lines[j][0] > indent:
                    sub.append(lines[j])
                    j += 1
                val, _ = _parse_block(sub, 0, indent + 2)
                seq.append(val)
                i = j
            else:
                seq.append(_value(rest))
                i += 1
        return seq, i
    out = {}
    while i < len(lines) and lines[i][0] == indent:
        content = lines[i][1]
        m = re.match(r"^(\"[^\"]*\"|'[^']*'|[^:]+?)\s*:(\s+(.*))?$", content)
        if not m:
            raise ValueError(f"line {content[:40]!r} is not 'key: value'")
        key = m.group(1).strip("\"'")
        rest = (m.group(3) or "").strip()
        rest_untagged = re.sub(r"^!!?[\w.:-]+\s*", "", rest)
        if not rest_untagged:
            if i + 1 < len(lines) and lines[i + 1][0] > indent:
                out[key], i = _parse_block(lines, i + 1, lines[i + 1][0])
            elif i + 1 < len(lines) and lines[i + 1][0] == indent and lines[i + 1][1].startswith("-"):
                out[key], i = _parse_block(lines, i + 1, indent)  # a sequence at the key's own indent
            else:
                out[key], i = None, i + 1
        else:
            out[key] = _value(rest)
            i += 1
    return out, i


def _parse_yaml(text: str) -> dict:
    lines = _logical_lines(text)
    if not lines:
        return {}
    data, i = _parse_block(lines, 0, lines[0][0])
    if i != len(lines):
        raise ValueError(f"line {lines[i][1][:40]!r} is indented unlike the lines before it")
    if not isinstance(data, dict):
        raise ValueError("the file is not a mapping of keys")
    return data


def _matrix(value, name: str, what: str):
    """Numbers of an OpenCV matrix node, a ROS {rows, cols, data} node or a plain list; (values, rows, cols)."""
    if isinstance(value, dict):
        data = value.get("data")
        rows, cols = value.get("rows"), value.get("cols")
        if data is None:
            raise ValueError(f"{name} has no data")
        flat = _flatten(data, name)
        if isinstance(rows, int) and isinstance(cols, int) and rows * cols != len(flat):
            raise ValueError(f"{name} says {rows}x{cols} but holds {len(flat)} numbers")
        return flat, rows, cols
    if isinstance(value, list):
        flat = _flatten(value, name)
        rows = len(value) if value and isinstance(value[0], list) else None
        return flat, rows, None
    raise ValueError(f"{name} is {value!r}, not a matrix ({what})")


def _flatten(data, name: str) -> list:
    out = []
    for v in data:
        if isinstance(v, list):
            out.extend(_flatten(v, name))
        elif isinstance(v, bool) or not isinstance(v, (int, float)):
            raise ValueError(f"{name} holds {v!r}, not a number")
        else:
            out.append(float(v))
    return out


def _pick(data: dict, keys: tuple):
    for k in keys:
        if k in data:
            return k, data[k]
    return None, None


def _interpret(data: dict, path: str) -> Calibration:
    def bad(msg):
        raise ConfigError(f"{path}: {msg}")

    kname, kval = _pick(data, _K_KEYS)
    if kname is None:
        bad(f"no camera matrix (looked for {', '.join(_K_KEYS[:3])})")
    try:
        kflat, _, _ = _matrix(kval, kname, "3x3")
    except ValueError as exc:
        bad(str(exc))
    if len(kflat) != 9:
        bad(f"{kname} has {len(kflat)} numbers, a camera matrix 9 (3x3)")
    K = np.array(kflat).reshape(3, 3)
    if not np.all(np.isfinite(K)):
        bad(f"{kname} holds a number that is not finite: {kflat}")
    if not (K[0, 0] > 0 and K[1, 1] > 0):
        bad(f"{kname}: focal lengths fx = {K[0, 0]:g}, fy = {K[1, 1]:g} are not both positive")
    if K[0, 1] != 0 or K[1, 0] != 0:
        bad(f"{kname} has skew ({K[0, 1]:g}, {K[1, 0]:g}); Blender renders zero-skew cameras only "
            f"(OpenCV's calibrateCamera gives zero skew)")
    if not np.allclose(K[2], [0.0, 0.0, 1.0]):
        bad(f"{kname}: last row is {K[2].tolist()}, not [0, 0, 1]")

    dname, dval = _pick(data, _D_KEYS)
    dist = []
    if dname is not None and dval is not None:
        try:
            dist, _, _ = _matrix(dval, dname, "1xN")
        except ValueError as exc:
            bad(str(exc))
    if not all(np.isfinite(dist)):
        bad(f"{dname} holds a number that is not finite: {dist}")
    if data.get("fisheye_model") not in (None, 0):  # OpenCV's sample writes its cv::fisheye result so
        bad(f"fisheye_model is {data['fisheye_model']!r}: a fisheye (equidistant) calibration, whose "
            f"coefficients k1-k4 are not the pinhole model's k1 k2 p1 p2; fisheye lenses are not modelled")
    model = data.get("distortion_model")
    if model is not None:
        if dname is None:  # the model names coefficients the file lacks: a cut file, not "no distortion"
            bad(f"distortion_model {model!r} but no distortion coefficients (looked for {', '.join(_D_KEYS[:3])}; "
                f"an empty list means none)")
        if model not in _ROS_MODELS:
            bad(f"distortion_model {model!r} is not one of {', '.join(_ROS_MODELS)} (equidistant fisheye lenses "
                f"are not modelled)")
        if len(dist) not in _ROS_MODELS[model] and not (len(dist) == 0):
            bad(f"{dname} has {len(dist)} coefficients; distortion_model {model} has "
                f"{' or '.join(map(str, _ROS_MODELS[model]))}")
    elif dist and len(dist) not in DIST_LENGTHS:
        bad(f"{dname} has {len(dist)} coefficients; OpenCV's models have {', '.join(map(str, DIST_LENGTHS))} "
            f"(k1 k2 p1 p2 [k3 [k4 k5 k6 [s1 s2 s3 s4]]]; the 14-term tilted-sensor model is not modelled)")

    sizes = []
    for keys, what in ((_W_KEYS, "width"), (_H_KEYS, "height")):
        name, v = _pick(data, keys)
        if name is None:
            bad(f"no image {what} (looked for {', '.join(keys[:2])})")
        if isinstance(v, float) and v.is_integer():  # some writers store the size as 640.
            v = int(v)
        if isinstance(v, bool) or not isinstance(v, int) or v < 8 or v > 16384:
            bad(f"{name} is {v!r}, not an image {what} in pixels (8-16384)")
        sizes.append(v)
    w, h = sizes
    if not (-0.5 <= K[0, 2] <= w - 0.5 and -0.5 <= K[1, 2] <= h - 0.5):
        bad(f"{kname}: principal point ({K[0, 2]:g}, {K[1, 2]:g}) lies outside the {w}x{h} image "
            f"(image_width x image_height): the size and the matrix are not of one calibration")
    if not has_distortion(dist):
        name = "none"
    else:
        name = model or {4: "plumb_bob", 5: "plumb_bob", 8: "rational_polynomial", 12: "thin_prism"}[len(dist)]
    return Calibration(K=tuple(tuple(float(x) for x in row) for row in K), dist=tuple(float(x) for x in dist),
                       width=int(w), height=int(h), model=name, path=path)


def parse_calibration_text(text: str, path: str) -> Calibration:
    """The :class:`Calibration` in ``text`` (the contents of ``path``, named in errors)."""
    stripped = text.lstrip("\ufeff").lstrip()
    try:
        if stripped.startswith("{"):
            data = json.loads(stripped)
            if not isinstance(data, dict):
                raise ValueError("the file is not a JSON object")
        else:
            data = _parse_yaml(stripped)
    except (ValueError, json.JSONDecodeError) as exc:
        raise ConfigError(f"{path}: not an OpenCV FileStorage or ROS camera_info file ({exc})") from None
    if "camera_matrix" not in data and "cameraMatrix" not in data:
        for key in ("camera", "calibration", "intrinsics_data"):
            if isinstance(data.get(key), dict):
                data = {**data[key], **{k: v for k, v in data.items() if k != key}}
                break
    return _interpret(data, path)


def load_calibration(path: str) -> Calibration:
    """The :class:`Calibration` in the file at ``path``; ConfigError naming it when it is unreadable or wrong.

    Read once per process while its bytes stay the same (the key has its size and time).
    """
    try:
        st = os.stat(path)
    except OSError as exc:
        raise ConfigError(f"{path}: cannot read the calibration file ({exc.strerror or exc})") from None
    return _load(os.path.abspath(path), st.st_size, st.st_mtime_ns)


@functools.lru_cache(maxsize=16)
def _load(path: str, size: int, mtime_ns: int) -> Calibration:
    try:
        with open(path, "rb") as fh:
            raw = fh.read()
        text = raw.decode("utf-8")
    except UnicodeDecodeError:
        raise ConfigError(f"{path}: not a text file (an OpenCV or ROS calibration is YAML or JSON text)") from None
    except OSError as exc:
        raise ConfigError(f"{path}: cannot read the calibration file ({exc.strerror or exc})") from None
    return parse_calibration_text(text, path)
