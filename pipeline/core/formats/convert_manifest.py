"""The hash manifest a conversion leaves in its folder, and the check of a converted folder against it.

A converted folder is the user's to train on, and its images may be hard links into the
dataset (``--link``): an image edited or augmented in place there changes the dataset's file
too. ``pipeline.convert`` therefore writes ``MANIFEST_NAME`` last, holding the SHA-256 of every
file it wrote, and :func:`check_converted` (which ``pipeline.check`` runs on a converted
folder) names each file whose bytes no longer match, and whether it is a hard link.
"""

from __future__ import annotations

import json
import os

from ..base.fileio import read_json, sha256_file

__all__ = ["MANIFEST_NAME", "MANIFEST_VERSION", "hash_folder", "manifest", "converted_target", "check_converted"]

MANIFEST_NAME = "amodal_studio_manifest.json"
MANIFEST_VERSION = 1


def hash_folder(folder: str) -> dict:
    """{path relative to ``folder`` ('/'-separated): SHA-256 hex} of every file under it (links followed)."""
    out = {}
    for top, dirs, files in os.walk(folder):
        dirs.sort()
        for name in sorted(files):
            path = os.path.join(top, name)
            rel = os.path.relpath(path, folder).replace(os.sep, "/")
            if rel != MANIFEST_NAME:
                out[rel] = sha256_file(path)
    return out


def manifest(target: str, source: str, images: str, digests: dict) -> dict:
    """The manifest's content: the ``--to`` target, the dataset it came from, the image mode and the hashes."""
    return {"written_by": "python -m pipeline.convert", "format_version": MANIFEST_VERSION, "target": target,
            "converted_from": os.path.abspath(source), "images": images, "sha256": digests}


def _read(folder: str):
    path = os.path.join(folder, MANIFEST_NAME)
    if not os.path.isfile(path):
        return None, f"{folder}: no {MANIFEST_NAME} (not written by python -m pipeline.convert, or it was removed)"
    try:
        data = read_json(path)
    except (OSError, ValueError) as exc:
        return None, f"{MANIFEST_NAME}: does not read as JSON ({exc})"
    if not (isinstance(data, dict) and data.get("format_version") == MANIFEST_VERSION
            and isinstance(data.get("target"), str) and isinstance(data.get("sha256"), dict)
            and all(isinstance(k, str) and isinstance(v, str) for k, v in data["sha256"].items())):
        return None, (f"{MANIFEST_NAME}: not a version {MANIFEST_VERSION} manifest "
                      f"({{format_version, target, sha256: {{file: hex digest}}}})")
    return data, None


def converted_target(folder: str) -> str | None:
    """The ``--to`` target a folder was converted to, from its manifest; None without a readable one."""
    data, _ = _read(folder)
    return data["target"] if data else None


def check_converted(folder: str) -> list[str]:
    """Violations of a converted folder: each file the converter wrote that is missing or whose bytes changed.

    Files added later (a trainer's label cache, the BOP toolkit's outputs) are not judged.
    A changed hard-linked file is named as such: its twin in the dataset changed with it.

    Returns:
        One line per problem, each naming the file; empty when every file is as written.
    """
    data, problem = _read(folder)
    if problem:
        return [problem]
    out = []
    for rel, want in sorted(data["sha256"].items()):
        path = os.path.join(folder, *rel.split("/"))
        if os.path.isabs(rel) or ".." in rel.split("/"):
            out.append(f"{MANIFEST_NAME}: {json.dumps(rel)} is not a path inside the folder")
        elif not os.path.isfile(path):
            out.append(f"{rel}: is missing (the converter wrote it)")
        elif sha256_file(path) != want:
            linked = os.stat(path).st_nlink > 1
            out.append(f"{rel}: its bytes differ from those the converter wrote"
                       + (" (a hard link: the dataset's own file changed with it)" if linked else ""))
    return out
