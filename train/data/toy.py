"""A toy amodal set made in numpy: flat shapes occluding flat shapes.

Each image holds a few rectangles, ellipses and triangles painted back to front, so every
shape's amodal mask is known exactly and its visible mask is what the shapes in front leave.
``export_toy_dataset`` writes it in this project's export schema (COCO JSON per split at
``DIR/annotations/<split>.json``, images under ``DIR/images/<split>/``), so the trainer, the
evaluator and the README example all read it like a real export.

With ``depth=True`` (``--depth``) each image also gets a depth map as the renderer writes one
(``depth/<split>/<id>.png``, uint16, ``depth_scale_mm``; ``depth_file`` in the image entry):
a tilted floor 0.8 m from the camera and each shape a tilted plate nearer than the ones it
was painted over; and ``depth_sensor/<split>/<id>.png`` (``depth_sensor_file``), the same
depth with the faults of a real sensor drawn on it (invalid pixels along depth edges and at
random, millimetre noise). That stand-in exercises the trainer's ``sensor`` path in tests;
real sensor depth comes from the renderer's ``[depth_sensor]`` models. The RGB and masks are
the same with or without depth (the depth draws from its own generator).

Every file goes through ``fileio.atomic_write``, and a split's old annotation file is removed
before any of its images is replaced: a write that fails or is killed part-way leaves whole
files only, and never an annotation file beside images it does not describe.

    python -m train.data.toy --out /tmp/toy --train 300 --val 60 [--depth]
"""

from __future__ import annotations

import io
from pathlib import Path

import numpy as np
from PIL import Image

from pipeline.core.annotation.occlusion import mask_fields
from pipeline.core.base.fileio import atomic_write, read_json, write_json
from pipeline.core.base.runner import ArgumentParser, BadInput, check_output_folder, command

from .picture import MAX_SIDE

SHAPES = ("rectangle", "ellipse", "triangle")
TOY_DESCRIPTION = "Amodal Studio toy set (train.data.toy)"


def shape_mask(kind: str, height: int, width: int, rng: np.random.Generator) -> np.ndarray:
    """One random shape, roughly centred in the image, as an (H, W) bool mask."""
    yy, xx = np.mgrid[0:height, 0:width]
    side = min(height, width)
    cx, cy = rng.uniform(0.25, 0.75) * width, rng.uniform(0.25, 0.75) * height
    a, b = rng.uniform(0.12, 0.25, size=2) * side
    if kind == "rectangle":
        return (np.abs(xx - cx) <= a) & (np.abs(yy - cy) <= b)
    if kind == "ellipse":
        return ((xx - cx) / a) ** 2 + ((yy - cy) / b) ** 2 <= 1.0
    angles = rng.uniform(0, 2 * np.pi) + np.array([0, 2 * np.pi / 3, 4 * np.pi / 3])
    px, py = cx + a * 1.3 * np.cos(angles), cy + b * 1.3 * np.sin(angles)
    inside = np.ones((height, width), bool)
    for i in range(3):
        j = (i + 1) % 3
        cross = (px[j] - px[i]) * (yy - py[i]) - (py[j] - py[i]) * (xx - px[i])
        sign = np.sign((px[j] - px[i]) * (py[(i + 2) % 3] - py[i]) - (py[j] - py[i]) * (px[(i + 2) % 3] - px[i]))
        inside &= cross * sign >= 0
    return inside


def make_toy_scene(
    rng: np.random.Generator, height: int = 128, width: int = 128, n_shapes: tuple[int, int] = (3, 5)
) -> tuple[np.ndarray, np.ndarray, list[str]]:
    """One toy image.

    Args:
        rng: generator for everything random.
        height: pixels.
        width: pixels.
        n_shapes: inclusive range of shapes per image.

    Returns:
        rgb: (H, W, 3) uint8.
        amodal: (K, H, W) bool, back-most shape first.
        kinds: K shape names.
    """
    k = int(rng.integers(n_shapes[0], n_shapes[1] + 1))
    rgb = np.clip(rng.normal(rng.uniform(60, 190), 12, size=(height, width, 3)), 0, 255)
    kinds = [SHAPES[int(rng.integers(len(SHAPES)))] for _ in range(k)]
    amodal = np.stack([shape_mask(kind, height, width, rng) for kind in kinds])
    for m in amodal:
        rgb[m] = rng.uniform(0, 255, size=3) + rng.normal(0, 6, size=(int(m.sum()), 3))
    return np.clip(rgb, 0, 255).astype(np.uint8), amodal, kinds


DEPTH_SCALE_MM = 0.1  # as presets/default.toml's output.depth_scale_mm


def toy_depth(amodal: np.ndarray, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """Ideal and sensor-like depth of a toy image, metres.

    Args:
        amodal: (K, H, W) bool, back-most shape first (painted in that order).
        rng: the image's own depth generator.

    Returns:
        (ideal, sensor): (H, W) float32 metres each; the sensor's is 0 where invalid.
    """
    _, h, w = amodal.shape
    yy, xx = np.mgrid[0:h, 0:w] / max(h, w) - 0.5
    gx, gy = rng.uniform(-0.02, 0.02, size=2)
    depth = 0.80 + gx * xx + gy * yy
    top = 0.78
    for m in amodal:  # each shape lies 1-4 cm above what it was painted over, slightly tilted
        top -= rng.uniform(0.01, 0.04)
        tx, ty = rng.uniform(-0.01, 0.01, size=2)
        depth = np.where(m, top + tx * xx + ty * yy, depth)
    ideal = depth.astype(np.float32)
    edge = np.zeros((h, w), bool)
    edge[:, 1:] |= np.abs(np.diff(ideal, axis=1)) > 0.005
    edge[1:, :] |= np.abs(np.diff(ideal, axis=0)) > 0.005
    edge[:, :-1] |= edge[:, 1:].copy()
    edge[:-1, :] |= edge[1:, :].copy()
    invalid = (edge & (rng.random((h, w)) < 0.6)) | (rng.random((h, w)) < 0.02)
    sensor = ideal + rng.normal(0, 0.002, size=(h, w)).astype(np.float32)
    return ideal, np.where(invalid, 0, sensor).astype(np.float32)


def _depth_png(depth_m: np.ndarray, path: Path) -> None:
    """uint16 PNG of metres as the renderer writes it (value * DEPTH_SCALE_MM = mm, 0 = invalid)."""
    _save_png(Image.fromarray(np.round(depth_m * 1000.0 / DEPTH_SCALE_MM).astype(np.uint16)), path)


def _save_png(image: Image.Image, path: Path) -> None:
    buf = io.BytesIO()
    image.save(buf, format="PNG")
    atomic_write(str(path), buf.getvalue())


def visible_masks(amodal: np.ndarray) -> np.ndarray:
    """(K, H, W) visible masks of back-to-front (K, H, W) amodal masks."""
    visible = amodal.copy()
    for i in range(len(amodal)):
        visible[i] &= ~amodal[i + 1 :].any(axis=0)
    return visible


def _annotation(ann_id: int, image_id: int, kind: str, amodal: np.ndarray, visible: np.ndarray, order: int) -> dict:
    return {
        "id": ann_id,
        "image_id": image_id,
        "category_id": SHAPES.index(kind) + 1,
        "iscrowd": 0,
        **mask_fields(amodal, visible),
        "order": order,
    }


def export_toy_dataset(
    out_dir: str | Path, splits: dict[str, int], seed: int = 0, size: int = 128, min_visible_px: int = 30,
    depth: bool = False,
) -> Path:
    """Write a toy set in this project's export schema.

    Args:
        out_dir: dataset folder to create.
        splits: images per split, e.g. ``{"train": 300, "val": 60}``.
        seed: one seed for the whole set; each split draws from its own child stream.
        size: image side, pixels.
        min_visible_px: shapes with fewer visible pixels are left out.
        depth: also write the ideal and sensor-like depth of each image (module docstring).

    Returns:
        ``out_dir`` as a Path.
    """
    out = Path(out_dir)
    (out / "annotations").mkdir(parents=True, exist_ok=True)
    for split in splits:  # an earlier set's split file must not outlive the images it describes
        (out / "annotations" / f"{split}.json").unlink(missing_ok=True)
    streams = np.random.SeedSequence(seed).spawn(len(splits))
    image_id = 0
    for (split, n_images), stream in zip(splits.items(), streams):
        rng = np.random.default_rng(stream)
        (out / "images" / split).mkdir(parents=True, exist_ok=True)
        images, anns = [], []
        for _ in range(n_images):
            image_id += 1
            rgb, amodal, kinds = make_toy_scene(rng, size, size)
            visible = visible_masks(amodal)
            file_name = f"images/{split}/{image_id:06d}.png"
            _save_png(Image.fromarray(rgb), out / file_name)
            entry = {"id": image_id, "file_name": file_name, "width": size, "height": size}
            if depth:
                ideal, sensor = toy_depth(amodal, np.random.default_rng([seed, image_id]))
                entry.update(depth_file=f"depth/{split}/{image_id:06d}.png",
                             depth_sensor_file=f"depth_sensor/{split}/{image_id:06d}.png", depth_scale_mm=DEPTH_SCALE_MM)
                _depth_png(ideal, out / entry["depth_file"])
                _depth_png(sensor, out / entry["depth_sensor_file"])
            images.append(entry)
            for k in range(len(kinds)):
                if visible[k].sum() >= min_visible_px:
                    anns.append(_annotation(image_id * 1000 + k + 1, image_id, kinds[k], amodal[k], visible[k], len(kinds) - k))
        coco = {
            "info": {"description": TOY_DESCRIPTION, "seed": seed},
            "licenses": [],
            "categories": [{"id": i + 1, "name": s, "supercategory": "shape"} for i, s in enumerate(SHAPES)],
            "images": images,
            "annotations": anns,
        }
        write_json(str(out / "annotations" / f"{split}.json"), coco)
    return out


def is_toy_set(path) -> bool:
    """Whether dataset folder ``path`` is a toy set this module wrote (it may be written again)."""
    try:
        info = read_json(str(Path(path) / "annotations" / "train.json")).get("info", {})
    except (ValueError, AttributeError):
        return False
    return isinstance(info, dict) and str(info.get("description", "")).startswith(TOY_DESCRIPTION)


def main(argv: list[str] | None = None) -> None:
    p = ArgumentParser(prog="python -m train.data.toy",
                       description="Write a toy amodal dataset in Amodal Studio's export schema.")
    p.add_argument("--out", required=True, help="dataset folder to create")
    p.add_argument("--train", type=int, default=300, help="training images")
    p.add_argument("--val", type=int, default=60, help="validation images")
    p.add_argument("--size", type=int, default=128, help="image side, pixels")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--force", action="store_true", help="write into --out even if it holds a dataset that is not a toy set")
    p.add_argument("--depth", action="store_true", help="also write ideal and sensor-like depth maps (RGB-D models)")
    a = p.parse_args(argv)
    check_output_folder(a.out, "--out", own=is_toy_set, force=a.force)
    for flag, n, least in (("--train", a.train, 1), ("--val", a.val, 0), ("--size", a.size, 16)):
        if n < least:
            raise BadInput(f"{flag}: expected at least {least}, got {n}")
    if a.size > MAX_SIDE:  # a set the trainer would refuse to read (train.data.picture)
        raise BadInput(f"--size: expected at most {MAX_SIDE} (the trainer's picture limit), got {a.size}")
    out = export_toy_dataset(a.out, {"train": a.train, "val": a.val}, seed=a.seed, size=a.size, depth=a.depth)
    for split in ("train", "val"):
        d = read_json(str(out / "annotations" / f"{split}.json"))
        print(f"{split}: {len(d['images'])} images, {len(d['annotations'])} instances -> {out / 'annotations' / (split + '.json')}")


cli = command(main, what="writing the toy set")


if __name__ == "__main__":
    raise SystemExit(cli())
