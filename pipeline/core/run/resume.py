"""What a render's resume finds in its folder: the finished images it keeps, those it must
render again, and the shared meshes it must restore.

A finished image (its record exists) is kept only when its record reads back as that
image's record, unedited (its content has the digest it was sealed with, ``writer.record_digest``),
passes the checks that judge one image (``checks.IMAGE_CHECKS``), and every
file it lists under ``sha256`` (RGB, depth, meshes) is there with those bytes. A damaged or
missing RGB, depth or record means rendering the image again (the render is deterministic
per image, so it comes back byte-identical). A mesh is shared by many images: the caller
rewrites it from the regenerated model when its bytes match what the records list, and
renders its images again otherwise.
"""

from __future__ import annotations

import os
import re
from dataclasses import dataclass, field

from ..base.fileio import read_json, sha256_file
from ..checks.checks import check_image
from ..folder.layout import image_paths, record_path
from ..folder.writer import RECORD_DIGEST, record_digest
from ..scene.plan import ImageJob

__all__ = ["MESH_REL", "DamagedMesh", "ResumeState", "inspect_finished"]

# A mesh path as the renderer writes it (``meshes/<asset>.ply``); a record naming another is damaged.
MESH_REL = re.compile(r"meshes/[A-Za-z0-9_.-]+\.ply")


@dataclass
class DamagedMesh:
    """A mesh file that finished images list but that is missing or holds other bytes.

    Attributes:
        rel: dataset-relative path (``meshes/<asset>.ply``).
        why: "is missing" or "does not match its sha256".
        users: [(job, the sha256 its record lists)] for every finished image that uses it.
    """

    rel: str
    why: str
    users: list = field(default_factory=list)


@dataclass
class ResumeState:
    """Finished images sorted by what a resume must do with them.

    Attributes:
        keep: jobs whose record and own files are sound (their meshes may be in ``meshes``).
        rerender: [(job, why)]: ``why`` names the first damaged file and what is wrong with it.
        meshes: {rel: DamagedMesh} of the damaged meshes finished images list (kept or not).
    """

    keep: list = field(default_factory=list)
    rerender: list = field(default_factory=list)
    meshes: dict = field(default_factory=dict)


def _record_problem(root: str, job: ImageJob, rec) -> str:
    """Why ``rec`` is not a sound record of ``job``'s image, or ""."""
    paths = image_paths(job.split, job.image_id)
    rel = paths["record"]
    if not (isinstance(rec, dict) and isinstance(rec.get("image"), dict) and isinstance(rec.get("annotations"), list)
            and all(isinstance(a, dict) for a in rec["annotations"])):
        return f"{rel} is not an image record ({{image: {{...}}, annotations: [...]}})"
    im = rec["image"]
    want = {"id": job.image_id, "split": job.split, "file_name": paths["rgb"], "depth_file": paths["depth"]}
    wrong = [k for k, v in want.items() if im.get(k) != v]
    if wrong:
        return f"{rel} is not the record of {job.split} image {job.image_id:06d} ({', '.join(wrong)} differ)"
    bad = sorted({repr(a.get("mesh_file")) for a in rec["annotations"]
                  if not (isinstance(a.get("mesh_file"), str) and MESH_REL.fullmatch(a["mesh_file"]))})
    if bad:
        return f"{rel} names mesh files outside meshes/ ({', '.join(bad[:3])})"
    if RECORD_DIGEST in rec and rec[RECORD_DIGEST] != record_digest(rec):
        return f"{rel} was edited since the run wrote it (its content no longer has its {RECORD_DIGEST})"
    digests = im.get("sha256")
    if digests is not None and not (isinstance(digests, dict) and all(isinstance(k, str) and isinstance(v, str)
                                                                      for k, v in digests.items())):
        return f"{rel}: its sha256 entry is not {{file: hex digest}}"
    return ""


def _file_problem(root: str, rel: str, want: str | None, hashes: dict) -> str:
    path = os.path.join(root, rel)
    if not os.path.isfile(path):
        return f"{rel} is missing"
    if want is None:
        return ""  # a record written before files were hashed: presence is all that can be told
    if not want:
        return f"{rel} has no sha256 in its record"
    if path not in hashes:
        hashes[path] = sha256_file(path)
    return "" if hashes[path] == want else f"{rel} does not match its sha256"


def inspect_finished(root: str, jobs: list) -> ResumeState:
    """Sort the ``jobs`` that have a record in dataset folder ``root`` (see :class:`ResumeState`).

    Reads every finished record and hashes every file they list; jobs without a record are
    left out (they are simply still to render).
    """
    state, hashes = ResumeState(), {}
    for job in jobs:
        path = record_path(root, job.split, job.image_id)
        if not os.path.exists(path):
            continue
        rel = image_paths(job.split, job.image_id)["record"]
        try:
            rec = read_json(path)
        except ValueError as exc:
            state.rerender.append((job, str(exc).replace(f"{path}:", rel, 1)))
            continue
        why = _record_problem(root, job, rec)
        if why:
            state.rerender.append((job, why))
            continue
        im = rec["image"]
        digests = im.get("sha256")
        listed = [im[key] for key in ("file_name", "depth_file", "depth_sensor_file") if key in im]
        for used in listed + [f for f in im.get("ir_files", []) if isinstance(f, str)]:
            why = why or _file_problem(root, used, None if digests is None else digests.get(used, ""), hashes)
        if not why:
            problems = check_image(root, job.split, rec)
            if problems:
                more = f" and {len(problems) - 1} more" if len(problems) > 1 else ""
                why = f"{rel} fails a check ({problems[0]}{more})"
        if why:
            state.rerender.append((job, why))
        else:
            state.keep.append(job)
        for mesh in sorted({a["mesh_file"] for a in rec["annotations"]}):
            listed = None if digests is None else digests.get(mesh, "")
            why = _file_problem(root, mesh, listed, hashes)
            if why:
                state.meshes.setdefault(mesh, DamagedMesh(mesh, why.removeprefix(f"{mesh} "))).users.append(
                    (job, listed))
    return state
