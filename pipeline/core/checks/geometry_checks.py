"""Geometry checks: camera matrices and poses are what they claim, and each exported mesh,
drawn with ``K`` and its pose, covers its own amodal mask.

A dataset can pass every byte and mask check and still mislead a pose or amodal model: a
translated ``t_cam``, a "rotation" that scales, two annotations whose masks were swapped
with every derived field kept consistent. These checks judge the geometry itself, with the
numpy rasteriser of ``geometry.rasterize_silhouette`` as an independent oracle (no Blender,
no depth test); ``checks.CHECKS`` runs them with the others.
"""

from __future__ import annotations

import os

import numpy as np

from ..annotation.rle import decode_checked
from ..camera.geometry import rasterize_silhouette, record_distortion
from ..folder.dataset import DatasetView

__all__ = ["ROTATION_TOL", "REPROJECT_SLACK_PX", "REPROJECT_BOUNDARY_FRACTION", "rotation_problem",
           "camera_matrix_problem", "boundary_px", "reprojection_tolerance", "check_geometry", "check_reprojection"]

# Poses are stored to 9 decimals from Blender's float32 matrices: about 3e-7 off orthonormal.
ROTATION_TOL = 1e-4
# Every instance's drawn mesh may differ from its amodal mask in at most
# REPROJECT_SLACK_PX + REPROJECT_BOUNDARY_FRACTION x (the drawn silhouette's boundary pixels):
# a pixel whose centre lies within a hair of an edge can go either way. The renders differ in
# at most 1 pixel (172 instances of 40-700 px in 24 quick images), while a 3 cm move of
# ``t_cam``, ``K`` scaled by 1.05 or two swapped masks differ along most of the boundary.
REPROJECT_SLACK_PX = 2
REPROJECT_BOUNDARY_FRACTION = 0.1
# An image remapped from a canvas (a calibrated camera's distortion or fx != fy: the record's
# ``label_supersampling`` N) takes each label from the nearest of N x N canvas samples per pixel,
# which moves an edge by up to 0.5 / N px: up to that share of the boundary pixels more may differ.


def _matrix3(value):
    """``value`` as a (3, 3) float array of finite numbers, else None (the numbers check names it)."""
    try:
        m = np.array(value, dtype=float)
    except (TypeError, ValueError):
        return None
    return m if m.shape == (3, 3) and np.isfinite(m).all() else None


def _vector3(value):
    try:
        v = np.array(value, dtype=float)
    except (TypeError, ValueError):
        return None
    return v if v.shape == (3,) and np.isfinite(v).all() else None


def rotation_problem(R: np.ndarray) -> str:
    """Why a (3, 3) matrix is not a rotation (orthonormal within ``ROTATION_TOL``, det +1), or ""."""
    off = float(np.abs(R.T @ R - np.eye(3)).max())
    if off > ROTATION_TOL:
        return f"is not orthonormal (R^T R differs from the identity by up to {off:.3g})"
    det = float(np.linalg.det(R))
    if abs(det - 1.0) > ROTATION_TOL:
        return f"has determinant {det:.4f}, not +1 (a reflection)"
    return ""


def camera_matrix_problem(K: np.ndarray, width, height) -> str:
    """Why a (3, 3) matrix is not a pinhole camera matrix for a ``width`` x ``height`` image, or "".

    Positive focal lengths, zero skew, last row [0, 0, 1] and the principal point inside the
    image (pixel centres on integers: -0.5 .. W - 0.5).
    """
    if not (K[0, 0] > 0 and K[1, 1] > 0):
        return f"focal lengths {K[0, 0]:g}, {K[1, 1]:g} are not both positive"
    if K[0, 1] != 0 or K[1, 0] != 0:
        return f"has skew ({K[0, 1]:g}, {K[1, 0]:g}); a camera matrix has zeros there"
    if not np.array_equal(K[2], [0.0, 0.0, 1.0]):
        return f"last row is {K[2].tolist()}, not [0, 0, 1]"
    if isinstance(width, int) and isinstance(height, int):
        cx, cy = K[0, 2], K[1, 2]
        if not (-0.5 <= cx <= width - 0.5 and -0.5 <= cy <= height - 0.5):
            return f"principal point ({cx:g}, {cy:g}) lies outside the {width}x{height} image"
    return ""


def _where(split: str, im: dict, ann: dict | None = None) -> str:
    s = f"{split} image {im.get('id')}"
    return s if ann is None else f"{s} annotation {ann.get('id')}"


def check_geometry(view: DatasetView) -> list[str]:
    """``K`` is a camera matrix, ``cam_R_world_from_cam`` and every pose's ``R_cam`` are rotations.

    Malformed values (not 3x3 finite numbers) are the numbers check's to name.
    """
    out = []
    for split in view.splits:
        for im, anns in view.image_annotations(split):
            K = _matrix3(im.get("K"))
            if K is not None:
                why = camera_matrix_problem(K, im.get("width"), im.get("height"))
                if why:
                    out.append(f"{_where(split, im)}: K {why}")
            R = _matrix3(im.get("cam_R_world_from_cam"))
            if R is not None and (why := rotation_problem(R)):
                out.append(f"{_where(split, im)}: cam_R_world_from_cam {why}")
            for ann in anns:
                pose = ann.get("pose")
                R = _matrix3(pose.get("R_cam")) if isinstance(pose, dict) else None
                if R is not None and (why := rotation_problem(R)):
                    out.append(f"{_where(split, im, ann)}: pose R_cam {why}")
    return out


def boundary_px(mask: np.ndarray) -> int:
    """Pixels of ``mask`` ((H, W) bool) with a 4-neighbour outside it (the image border counts as outside)."""
    p = np.pad(mask, 1)
    return int((mask & ~(p[:-2, 1:-1] & p[2:, 1:-1] & p[1:-1, :-2] & p[1:-1, 2:])).sum())


def reprojection_tolerance(drawn: np.ndarray, label_supersampling: int | None = None) -> int:
    """Pixels in which an amodal mask may differ from the silhouette ``drawn`` ((H, W) bool); with the
    ``label_supersampling`` of an image remapped from a canvas, its resampling's share more."""
    share = REPROJECT_BOUNDARY_FRACTION
    if isinstance(label_supersampling, int) and not isinstance(label_supersampling, bool) and label_supersampling >= 1:
        share += 0.5 / label_supersampling
    return REPROJECT_SLACK_PX + int(share * boundary_px(drawn))


def _drawn_images(view: DatasetView, max_images: int | None) -> list:
    """Every (split, image, annotations), or up to ``max_images`` spread evenly over all splits' images."""
    every = [(split, im, anns) for split in view.splits for im, anns in view.image_annotations(split)]
    if max_images is None or len(every) <= max_images:
        return every
    picks = sorted({int(round(i)) for i in np.linspace(0, len(every) - 1, max_images)})
    return [every[i] for i in picks]


def _load_mesh(path: str, cache: dict):
    if path not in cache:
        import trimesh

        try:
            mesh = trimesh.load(path, process=False, force="mesh")
            cache[path] = (np.asarray(mesh.vertices, float), np.asarray(mesh.faces))
        except Exception:  # a damaged mesh: the files and disjoint_geometry checks name it
            cache[path] = None
    return cache[path]


def check_reprojection(view: DatasetView, max_images: int | None = None) -> list[str]:
    """Each exported mesh, drawn with ``K`` (and the lens distortion the image carries) and its pose,
    is its amodal mask, up to the edge pixels.

    Judged on every instance of every image (``max_images`` images spread over the dataset
    when given; 0 draws none): the drawn silhouette and the amodal mask may differ in at most
    ``reprojection_tolerance`` pixels. A wrong ``t_cam`` or ``R_cam``, a wrong ``K``, masks
    that belong to another annotation, or an amodal mask cut down to the visible one fail it.
    """
    out, meshes = [], {}
    for split, im, anns in _drawn_images(view, None if max_images is None else max(max_images, 0)):
        h, w = im.get("height"), im.get("width")
        K = _matrix3(im.get("K"))
        if K is None or not (isinstance(h, int) and isinstance(w, int)) or camera_matrix_problem(K, w, h):
            continue  # the numbers and geometry checks name it
        for ann in anns:
            amodal, _ = decode_checked(ann.get("segmentation"), h, w)
            pose = ann.get("pose")
            rel = ann.get("mesh_file")
            if amodal is None or not isinstance(pose, dict) or not isinstance(rel, str):
                continue
            R, t = _matrix3(pose.get("R_cam")), _vector3(pose.get("t_cam"))
            path = os.path.join(view.root, rel)
            mesh = _load_mesh(path, meshes) if os.path.isfile(path) else None
            if R is None or t is None or mesh is None:
                continue
            drawn = rasterize_silhouette(mesh[0] @ R.T + t, mesh[1], K, h, w, dist=record_distortion(im))
            differ, allowed = int((drawn ^ amodal).sum()), reprojection_tolerance(drawn, im.get("label_supersampling"))
            if differ > allowed:
                out.append(f"{_where(split, im, ann)}: its mesh {rel} drawn with K and its pose ({int(drawn.sum())} px) "
                           f"differs from its amodal mask ({int(amodal.sum())} px) in {differ} px, more than the "
                           f"{allowed} px its edge allows")
    return out
