"""Readers for amodal annotation files, all producing one ``AmodalSet``.

Formats (REFERENCE.md section 4):

- ``amodal_studio``: this project's export, ``DIR/annotations/<split>.json``; the UOAIS-style
  schema plus ``occlude_rate`` and ``inmodal_seg`` / ``inmodal_bbox`` aliases.
- ``uoais``: ``segmentation`` (amodal RLE), ``visible_mask``, ``occluded_mask``,
  ``occluded_rate``, ``bbox``, ``visible_bbox``.
- ``cocoa_cls``: ``COCO_amodal_*_with_classes.json``; ``segmentation`` (amodal RLE or polygons),
  ``visible_mask`` (RLE; absent when not occluded), ``occlude_rate``, ``bbox`` (amodal).
- ``kins2020``: ``update_*_2020.json``; ``a_segm`` / ``i_segm`` polygons, ``a_bbox`` / ``i_bbox``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from pipeline.core.base.fileio import read_json

from ..errors import InputError, MissingInput
from .picture import check_entry_size
from .rle import decode_mask, rle_area, rle_bbox, to_rle

FORMATS = ("amodal_studio", "uoais", "cocoa_cls", "kins2020")


@dataclass(frozen=True)
class ImageInfo:
    """One image: ``path`` on disk and its size in pixels; for this project's exports also the
    depth PNGs its record names (``depth_file``, ``depth_sensor_file``; None when absent) and
    their unit ``depth_scale_mm`` (stored value * depth_scale_mm = millimetres)."""

    id: int
    path: Path
    height: int
    width: int
    depth_path: Path | None = None
    depth_sensor_path: Path | None = None
    depth_scale_mm: float | None = None

    def depth_file(self, depth: str) -> Path | None:
        """The depth PNG of source ``depth`` (``ideal`` or ``sensor``), or None."""
        return self.depth_path if depth == "ideal" else self.depth_sensor_path if depth == "sensor" else None


@dataclass(frozen=True)
class Instance:
    """One annotated object.

    Attributes:
        ann_id: annotation id in the source file.
        image_id: id of its ``ImageInfo``.
        category_id: source category.
        amodal: compressed RLE (bytes counts) of the whole object.
        visible: compressed RLE of the visible part.
        visible_bbox: ``(x, y, w, h)`` of the visible mask, pixels.
        amodal_bbox: ``(x, y, w, h)`` of the amodal mask, pixels.
    """

    ann_id: int
    image_id: int
    category_id: int
    amodal: dict
    visible: dict
    visible_bbox: tuple
    amodal_bbox: tuple


@dataclass
class AmodalSet:
    """Images and instances of one split, whatever file format they came from."""

    name: str
    format: str
    images: dict[int, ImageInfo]
    instances: list[Instance]

    def masks(self, i: int) -> tuple[np.ndarray, np.ndarray]:
        """(amodal, visible) full-image ``(H, W) bool`` masks of instance ``i``."""
        inst = self.instances[i]
        return decode_mask(inst.amodal), decode_mask(inst.visible)

    def check_images(self) -> None:
        """Every image an instance uses exists, is a picture and has the size its entry says
        (``check_image_files``).

        Raises:
            InputError: naming the first image that is missing, not a picture or of another size,
                and how many are.
        """
        check_image_files(self.images[i] for i in sorted({inst.image_id for inst in self.instances}))

    def check_depth(self, depth: str, flag: str = "data.depth") -> None:
        """Every image an instance uses has a depth PNG of source ``depth`` that is a 16-bit
        picture of the image's size (``check_depth_files``); ``none`` checks nothing.

        Raises:
            InputError: naming ``flag``, the format or file and the first image without usable depth.
        """
        if depth != "none":
            infos = [self.images[i] for i in sorted({inst.image_id for inst in self.instances})]
            check_depth_files(infos, depth, self.format, self.name, flag)


def depth_entries(im: dict, image_root: Path, where: str) -> dict:
    """``ImageInfo``'s depth fields from an image entry (``depth_file``, ``depth_sensor_file``,
    ``depth_scale_mm``; each may be absent).

    Raises:
        InputError: naming ``where`` when one is present but not a path / a positive number.
    """
    out = {}
    for key, field in (("depth_file", "depth_path"), ("depth_sensor_file", "depth_sensor_path")):
        if key in im:
            if not isinstance(im[key], str) or not im[key]:
                raise InputError(f"{where}: {key} must be a file path, got {im[key]!r:.60}")
            out[field] = image_root / im[key]
    if "depth_scale_mm" in im:
        v = im["depth_scale_mm"]
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or v <= 0:
            raise InputError(f"{where}: depth_scale_mm must be a positive number, got {v!r:.60}")
        out["depth_scale_mm"] = float(v)
    return out


def check_depth_files(infos, depth: str, fmt: str, source: str, flag: str) -> None:
    """Each ``ImageInfo`` has a depth PNG of source ``depth`` with its unit, readable at its size.

    Reads the file headers only. COCOA-cls and KINS carry no depth at all: that is said first.

    Raises:
        InputError: naming ``flag`` and the first image without usable depth, and how many are.
    """
    from .depth import RECORD_KEYS
    from .picture import PictureTooLarge, open_picture

    key = RECORD_KEYS[depth]
    if fmt in ("cocoa_cls", "kins2020"):
        raise InputError(f"{flag} {depth}: {fmt} annotations ({source}) carry no depth; an RGB-D model trains "
                         f"on this project's exports (their {key} images); use {flag} none here")
    problems = []
    for info in infos:
        path = info.depth_file(depth)
        if path is None:
            what = "sensor depth (render with a [depth_sensor] kind other than 'ideal')" if depth == "sensor" else "depth"
            problems.append(f"image {info.id} ({info.path.name}) of {source} has no {key}: no {what}")
            continue
        if info.depth_scale_mm is None:
            problems.append(f"image {info.id} of {source} names {key} but no depth_scale_mm")
            continue
        try:
            with open_picture(path) as pic:
                size, mode = pic.size, pic.mode
        except MissingInput:
            problems.append(f"depth image {path} is missing")
            continue
        except PictureTooLarge as exc:
            problems.append(f"depth {exc}")
            continue
        except InputError:
            problems.append(f"depth image {path} is not a readable picture")
            continue
        if mode not in ("I;16", "I;16B", "I;16L", "I") or size != (info.width, info.height):
            problems.append(f"depth image {path} is a {mode} {size[0]}x{size[1]} picture, not 16-bit "
                            f"{info.width}x{info.height}")
    if problems:
        more = f" (and {len(problems) - 1} more)" if len(problems) > 1 else ""
        raise InputError(f"{flag} {depth}: {problems[0]}{more}")


def check_image_files(infos) -> None:
    """Each ``ImageInfo`` of ``infos`` exists, is a picture within ``picture.MAX_PIXELS`` and has
    the size its entry says.

    Reads the file headers only (no decoding), so it is cheap enough to run before any work.

    Raises:
        InputError: naming the first image that is missing, not a picture or of another size,
            and how many are.
    """
    from .picture import PictureTooLarge, open_picture

    problems = []
    for info in infos:
        try:
            with open_picture(info.path) as pic:
                size = pic.size
        except MissingInput:
            problems.append(f"image {info.path} is missing")
            continue
        except PictureTooLarge as exc:
            problems.append(str(exc))
            continue
        except InputError:
            problems.append(f"image {info.path} is not a readable picture")
            continue
        if size != (info.width, info.height):
            problems.append(f"image {info.path} is {size[0]}x{size[1]} pixels, its image entry "
                            f"says {info.width}x{info.height}")
    if problems:
        more = f" (and {len(problems) - 1} more)" if len(problems) > 1 else ""
        raise InputError(f"{problems[0]}{more}")


def detect_format(data: dict, source: str) -> str:
    """Name the format of a loaded annotation file from its annotation keys.

    Raises:
        ValueError: naming ``source`` when no annotation matches a known schema.
    """
    anns = data.get("annotations") or []
    if not anns:
        raise InputError(f"{source}: no annotations to detect the format from; pass the format explicitly")
    keys = set(anns[0])
    if {"a_segm", "i_segm"} & keys:
        return "kins2020"
    if "regions" in keys:
        raise InputError(f"{source}: original COCOA (per-image 'regions'); convert it to COCOA-cls first")
    if "visible_mask" in keys and "inmodal_seg" in keys:
        return "amodal_studio"
    if "visible_mask" in keys and "occluded_mask" in keys:
        return "uoais"
    if "visible_mask" in keys or "occlude_rate" in keys:
        return "cocoa_cls"
    raise InputError(
        f"{source}: unknown annotation format (first annotation has keys {sorted(keys)}); "
        f"expected one of {FORMATS}"
    )


def _fields(fmt: str) -> tuple[str, str]:
    """(amodal key, visible key) of a format."""
    return ("a_segm", "i_segm") if fmt == "kins2020" else ("segmentation", "visible_mask")


def load_annotations(
    ann_file: str | Path, image_root: str | Path, fmt: str = "auto", min_visible_area: int = 1
) -> AmodalSet:
    """Read one annotation file into an ``AmodalSet``.

    Instances whose visible mask has fewer than ``min_visible_area`` pixels are dropped:
    without a visible mask there is nothing to crop on.

    Args:
        ann_file: COCO-style JSON file.
        image_root: folder that image ``file_name`` entries are relative to.
        fmt: one of ``FORMATS`` or ``"auto"``.
        min_visible_area: pixels.

    Raises:
        FileNotFoundError: naming a missing annotation file or image folder.
        ValueError: for an unknown format or a malformed annotation (naming file and id).
    """
    ann_file, image_root = Path(ann_file), Path(image_root)
    if not ann_file.is_file():
        raise MissingInput(f"annotation file not found: {ann_file}")
    if not image_root.is_dir():
        raise MissingInput(f"image folder not found: {image_root}")
    try:
        data = read_json(str(ann_file))  # strict (no NaN), errors name the file
    except ValueError as e:
        raise InputError(str(e)) from None
    if not isinstance(data, dict):
        raise InputError(f"{ann_file}: not a COCO annotation file (a JSON {type(data).__name__}, not an object)")
    if not isinstance(data.get("annotations", []), list):
        raise InputError(f"{ann_file}: expected a COCO-style object with an 'annotations' list")
    if fmt == "auto":
        fmt = detect_format(data, str(ann_file))
    elif fmt not in FORMATS:
        raise InputError(f"unknown data format {fmt!r}; choose 'auto' or one of {FORMATS}")
    try:
        images = {
            int(im["id"]): ImageInfo(int(im["id"]), image_root / im["file_name"], int(im["height"]), int(im["width"]),
                                     **depth_entries(im, image_root, f"{ann_file}: image {im['id']}"))
            for im in data.get("images", [])
        }
    except InputError:
        raise
    except (KeyError, TypeError, ValueError) as e:
        raise InputError(f"{ann_file}: malformed 'images' entry ({type(e).__name__}: {e})") from None
    for im in images.values():
        check_entry_size(im.width, im.height, f"{ann_file}: image {im.id}")
    amodal_key, visible_key = _fields(fmt)
    instances = []
    for ann in data.get("annotations", []):
        where = f"{ann_file}: annotation {ann.get('id') if isinstance(ann, dict) else ann!r}"
        try:
            inst = _instance(ann, images, amodal_key, visible_key, fmt, min_visible_area, where, len(instances))
        except InputError:
            raise
        except (KeyError, TypeError, ValueError, AttributeError) as e:
            raise InputError(f"{where}: malformed ({type(e).__name__}: {e})") from None
        if inst is not None:
            instances.append(inst)
    return AmodalSet(name=ann_file.stem, format=fmt, images=images, instances=instances)


def _instance(ann, images, amodal_key, visible_key, fmt, min_visible_area, where, n) -> Instance | None:
    """One annotation as an ``Instance``, or None when its visible mask is too small."""
    im = images.get(int(ann["image_id"]))
    if im is None:
        raise InputError(f"{where} refers to unknown image_id {ann['image_id']}")
    if amodal_key not in ann:
        raise InputError(f"{where} has no {amodal_key!r} (format {fmt})")
    try:
        amodal = to_rle(ann[amodal_key], im.height, im.width)
        # COCOA-cls leaves visible_mask out for objects that are not occluded.
        visible = to_rle(ann[visible_key], im.height, im.width) if visible_key in ann else amodal
    except (ValueError, TypeError, KeyError) as exc:  # pycocotools: "Invalid RLE mask representation"
        raise InputError(f"{where}: {amodal_key} or {visible_key} is not a valid mask ({exc})") from None
    if list(amodal["size"]) != [im.height, im.width] or list(visible["size"]) != [im.height, im.width]:
        raise InputError(f"{where}: mask size differs from image size {im.height}x{im.width}")
    if rle_area(visible) < max(min_visible_area, 1):
        return None
    return Instance(
        ann_id=int(ann.get("id", n)),
        image_id=im.id,
        category_id=int(ann.get("category_id", 1)),
        amodal=amodal,
        visible=visible,
        visible_bbox=rle_bbox(visible),
        amodal_bbox=rle_bbox(amodal),
    )


def resolve_split(root: str | Path, split: str) -> tuple[Path, Path]:
    """(annotation file, image root) of a split in this project's layout ``DIR/annotations/<split>.json``."""
    root = Path(root)
    return root / "annotations" / f"{split}.json", root
