"""What shapes a dataset besides its preset values: the bytes of the user's mesh folder,
calibration file and depth-sensor profile file, and the renderer's identity, kept in
``DIR/fingerprint.json``.

The folder policy (``dataset.prepare_output``) and merge compare two fingerprints with
:func:`fingerprint_changes` and refuse a folder made from other inputs, naming what changed.
"""

from __future__ import annotations

import os

from ..base.fileio import read_json, sha256_file
from ..config.config import ConfigError, SceneConfig
from ..config.depth_profiles import is_profile_path
from .layout import FINGERPRINT_NAME

__all__ = ["FINGERPRINT_NAME", "mesh_fingerprint", "input_fingerprint", "read_fingerprint", "fingerprint_changes"]


def mesh_fingerprint(mesh_dir: str) -> dict:
    """{path relative to ``mesh_dir``: sha256 of its bytes} for every file under it.

    Every file counts, not only the mesh files a loader picks (materials, textures, a BOP
    models_info.json all shape the data); hidden files and folders (``.git``, ``.DS_Store``)
    are left out.
    """
    out = {}
    if not mesh_dir:
        return out
    for dirpath, dirs, files in os.walk(mesh_dir):
        dirs[:] = sorted(d for d in dirs if not d.startswith("."))
        for name in sorted(files):
            if name.startswith("."):
                continue
            path = os.path.join(dirpath, name)
            if os.path.isfile(path):
                out[os.path.relpath(path, mesh_dir).replace(os.sep, "/")] = sha256_file(path)
    return out


def input_fingerprint(cfg: SceneConfig, renderer: dict | None = None) -> dict:
    """What shapes the data besides the preset values (those are in config.toml).

    Args:
        renderer: the renderer's identity (``generate.renderer_fingerprint()``: Blender
            version, build, OIDN); None where no renderer runs (merge, the farm driver).
    """
    out = {"meshes": mesh_fingerprint(cfg.objects.mesh_dir), "renderer": renderer}
    if cfg.camera.calibration:
        out["calibration"] = {os.path.basename(cfg.camera.calibration): sha256_file(cfg.camera.calibration)}
    profile = cfg.depth_sensor.profile
    if profile and is_profile_path(profile) and os.path.isfile(profile):
        # A user's depth-sensor profile file: its numbers shape every sensor image.
        out["depth_sensor_profile"] = sha256_file(profile)
    return out


def fingerprint_changes(theirs: dict, mine: dict) -> list[str]:
    """What differs between two fingerprints, one phrase per kind of change; [] when nothing does.

    Renderers are compared only where both fingerprints name one.
    """
    out = []
    a, b = theirs.get("meshes") or {}, mine.get("meshes") or {}
    changed = sorted(k for k in set(a) & set(b) if a[k] != b[k])
    added, removed = sorted(set(b) - set(a)), sorted(set(a) - set(b))
    for label, names in (("changed", changed), ("added", added), ("removed", removed)):
        if names:
            more = f" and {len(names) - 5} more" if len(names) > 5 else ""
            out.append(f"mesh_dir files {label} since: {', '.join(names[:5])}{more}")
    ca, cb = theirs.get("calibration") or {}, mine.get("calibration") or {}
    if ca != cb:
        name = ", ".join(sorted(set(ca) | set(cb)))
        out.append(f"camera.calibration file {name} " + ("changed since" if ca and cb else
                                                        "added since" if cb else "removed since"))
    pa, pb = theirs.get("depth_sensor_profile"), mine.get("depth_sensor_profile")
    if pa != pb and (pa or pb):
        out.append(f"the depth_sensor.profile file's content changed since (sha256 {str(pa)[:12]} there, "
                   f"{str(pb)[:12]} here)")
    ra, rb = theirs.get("renderer"), mine.get("renderer")
    if ra and rb and ra != rb:
        keys = [k for k in sorted(set(ra) | set(rb)) if ra.get(k) != rb.get(k)]
        out.append("renderer " + ", ".join(f"{k} {ra.get(k)!r} there, {rb.get(k)!r} here" for k in keys))
    return out


def read_fingerprint(out_dir: str):
    """The fingerprint stored in ``out_dir``, or None when it has none (made by an older version).

    Raises:
        ConfigError: naming the file when it is damaged or not a fingerprint.
    """
    path = os.path.join(out_dir, FINGERPRINT_NAME)
    if not os.path.exists(path):
        return None
    try:
        data = read_json(path)
    except ValueError as exc:
        raise ConfigError(f"{exc}; it is damaged: use a new --out folder") from None
    if not (isinstance(data, dict) and isinstance(data.get("meshes"), dict)
            and (data.get("renderer") is None or isinstance(data.get("renderer"), dict))):
        raise ConfigError(f"{path}: not an Amodal Studio fingerprint (meshes, renderer); use a new --out folder")
    return data
