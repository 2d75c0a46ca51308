"""Pictures of a dataset for a look at a glance: mask overlays, a contact sheet, an occlusion histogram.

Drawn with Pillow alone (no matplotlib), so the checker runs wherever the core runs.
"""

from __future__ import annotations

import colorsys
import os

import numpy as np
from PIL import Image, ImageDraw, ImageFont

from .occlusion import OCCLUSION_BINS
from .dataset import DatasetView
from .rle import decode_checked

__all__ = ["LAYERS", "instance_colour", "overlay_pixels", "overlay_image", "outline", "contact_sheet", "tile_grid", "save_picture", "occlusion_histogram",
           "write_pictures"]

OCCLUDED_HATCH_PERIOD = 4  # px of the drawn picture between hatch lines
BIN_COLOURS = {"low": (214, 238, 214), "medium": (250, 236, 204), "high": (246, 214, 214)}


def instance_colour(k: int) -> tuple[int, int, int]:
    """A bright colour for the k-th instance, well apart from its neighbours (golden-ratio hues)."""
    r, g, b = colorsys.hsv_to_rgb((k * 0.618034) % 1.0, 0.85, 1.0)
    return int(r * 255), int(g * 255), int(b * 255)


def _upscale(a: np.ndarray, s: int) -> np.ndarray:
    return a if s == 1 else np.repeat(np.repeat(a, s, axis=0), s, axis=1)


def outline(mask: np.ndarray) -> np.ndarray:
    """(H, W) bool, the mask's pixels with a 4-neighbour outside it (image border counts as outside)."""
    p = np.pad(mask, 1)
    inner = p[:-2, 1:-1] & p[2:, 1:-1] & p[1:-1, :-2] & p[1:-1, 2:]
    return mask & ~inner


def _text(draw: ImageDraw.ImageDraw, xy, text: str, fill=(255, 255, 255)) -> None:
    """Text with a one-pixel black halo, centred on ``xy``, in Pillow's default font."""
    font = ImageFont.load_default()
    x0, y0, x1, y1 = draw.textbbox((0, 0), text, font=font)
    x, y = xy[0] - (x1 + x0) / 2, xy[1] - (y1 + y0) / 2
    for dx, dy in ((-1, 0), (1, 0), (0, -1), (0, 1), (-1, -1), (1, 1), (-1, 1), (1, -1)):
        draw.text((x + dx, y + dy), text, fill=(0, 0, 0), font=font)
    draw.text((x, y), text, fill=fill, font=font)


LAYERS = ("visible", "occluded", "amodal")


def _hatch(h: int, w: int, period: int, flip: bool) -> np.ndarray:
    yy, xx = np.mgrid[0:h, 0:w]
    return ((xx - yy if flip else xx + yy) % period) == 0


def overlay_pixels(rgb: np.ndarray, instances: list[tuple[int, np.ndarray, np.ndarray]], scale: int = 1,
                   layers=LAYERS) -> np.ndarray:
    """The masks painted over the image, as an (H * scale, W * scale, 3) uint8 array.

    The one overlay painter of the project (``pipeline.check``'s pictures, the add-on's
    Render Preview and dataset browser). Layers, each drawn over everything before it:

    - ``visible``: each instance's visible pixels tinted in its colour;
    - ``occluded``: the hidden part (amodal and not visible) hatched in the instance's
      colour with a dark line beside every stroke, drawn *over* whatever hides it (the
      occluder's tint included), so hidden parts stay visible; neighbouring instances
      hatch in opposite directions;
    - ``amodal``: the amodal outline in the colour, on top.

    Args:
        rgb: (H, W, 3) uint8 photo.
        instances: (id, amodal (H, W) bool, visible (H, W) bool) per instance; the k-th gets
            ``instance_colour(k)``.
        scale: whole enlargement factor (nearest neighbour), so thin hatching stays legible.
        layers: which of ``LAYERS`` to draw.
    """
    unknown = set(layers) - set(LAYERS)
    if unknown:
        raise ValueError(f"unknown overlay layers {sorted(unknown)}; choose from {LAYERS}")
    h, w = rgb.shape[:2]
    s = max(1, int(scale))
    base = _upscale(rgb[..., :3].astype(np.float32), s)
    out = base * 0.75
    masks = [(np.array(instance_colour(k), np.float32), _upscale(a, s), _upscale(v, s))
             for k, (_id, a, v) in enumerate(instances)]
    period = max(OCCLUDED_HATCH_PERIOD, 2 * s + 2)
    if "visible" in layers:
        for colour, _a, v in masks:
            out[v] = 0.45 * base[v] + 0.55 * colour
    if "occluded" in layers:
        for k, (colour, a, v) in enumerate(masks):
            occluded = a & ~v
            if not occluded.any():
                continue
            flip = k % 2 == 1
            line = _hatch(h * s, w * s, period, flip)
            stroke = line.copy()
            for d in range(1, s // 2 + 1):  # strokes about s/2 + 1 px wide at scale s
                stroke |= np.roll(line, d, axis=1)
            shadow = np.roll(stroke, -1 if flip else 1, axis=0) & ~stroke
            out[occluded & shadow] = 0.0
            out[occluded & stroke] = colour
    if "amodal" in layers:
        for colour, a, _v in masks:
            out[outline(a)] = colour
    return np.clip(np.rint(out), 0, 255).astype(np.uint8)


def overlay_image(rgb: np.ndarray, instances: list[tuple[int, np.ndarray, np.ndarray]],
                  min_width: int = 384, title: str = "", layers=LAYERS) -> Image.Image:
    """One image with its masks drawn over it (see ``overlay_pixels``), ids written at the visible centres.

    Args:
        rgb: (H, W, 3) uint8 photo.
        instances: (annotation id, amodal (H, W) bool, visible (H, W) bool) per instance.
        min_width: the picture is enlarged by a whole factor until it is at least this wide, px.
        title: caption written in a bar above the picture.
        layers: which of ``LAYERS`` to draw.

    Returns:
        RGB image of size (W * s, H * s + bar).
    """
    h, w = rgb.shape[:2]
    s = max(1, -(-min_width // w))
    out = overlay_pixels(rgb, instances, s, layers)
    labels = []
    for ann_id, amodal, visible in instances:
        ys, xs = np.nonzero(visible if visible.any() else amodal)
        if len(xs):
            labels.append((str(ann_id), ((xs.mean() + 0.5) * s, (ys.mean() + 0.5) * s)))
    bar = 14 if title else 0
    img = Image.new("RGB", (w * s, h * s + bar), (32, 32, 32))
    img.paste(Image.fromarray(out), (0, bar))
    draw = ImageDraw.Draw(img)
    if title:
        draw.text((3, 1), title, fill=(230, 230, 230), font=ImageFont.load_default())
    for text, (x, y) in labels:
        _text(draw, (x, y + bar), text)
    return img


def contact_sheet(images: list[Image.Image], columns: int = 4, thumb_width: int = 256) -> Image.Image:
    """Thumbnails of ``images`` in a grid, ``columns`` wide, each scaled to ``thumb_width`` px."""
    if not images:
        raise ValueError("contact_sheet needs at least one image")
    thumbs = [im.resize((thumb_width, max(1, round(im.height * thumb_width / im.width))), Image.LANCZOS)
              for im in images]
    cols = min(columns, len(thumbs))
    rows = -(-len(thumbs) // cols)
    cell_h, gap = max(t.height for t in thumbs), 4
    sheet = Image.new("RGB", (cols * (thumb_width + gap) + gap, rows * (cell_h + gap) + gap), (16, 16, 16))
    for i, t in enumerate(thumbs):
        r, c = divmod(i, cols)
        sheet.paste(t, (gap + c * (thumb_width + gap), gap + r * (cell_h + gap)))
    return sheet


def tile_grid(tiles: list[Image.Image], columns: int, gap: int, background=(255, 255, 255)) -> Image.Image:
    """``tiles`` (each the size of the first) in rows of ``columns``, ``gap`` px apart, on ``background``."""
    tw, th = tiles[0].size
    rows = -(-len(tiles) // columns)
    sheet = Image.new("RGB", (columns * tw + (columns - 1) * gap, rows * th + (rows - 1) * gap), background)
    for k, tile in enumerate(tiles):
        sheet.paste(tile, ((k % columns) * (tw + gap), (k // columns) * (th + gap)))
    return sheet


def save_picture(image: Image.Image, path: str) -> None:
    """Write ``image`` as an optimised PNG at ``path``, making its folder."""
    os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
    image.save(path, optimize=True)


def occlusion_histogram(rates: list[float], width: int = 640, height: int = 360, step: float = 0.05) -> Image.Image:
    """Histogram of occlusion rates (fractions in [0, 1]) with the paper's low/medium/high bins shaded.

    Each bin's band is labelled with its instance count and share; bars are ``step`` wide.
    """
    left, right, top, bottom = 48, 16, 40, 36
    img = Image.new("RGB", (width, height), (255, 255, 255))
    d = ImageDraw.Draw(img)
    font = ImageFont.load_default()
    pw, ph = width - left - right, height - top - bottom
    nbars = int(round(1 / step))
    r = np.clip(np.asarray(rates, float), 0.0, 1.0)
    hist = np.bincount(np.minimum((r / step).astype(int), nbars - 1), minlength=nbars) if len(r) else np.zeros(nbars, int)
    ymax = max(1, int(hist.max()))

    def x_at(f):
        return left + f * pw

    total = max(1, len(r))
    for name, lo, hi in OCCLUSION_BINS:
        n = int(((r >= lo) & ((r < hi) | (hi == OCCLUSION_BINS[-1][2]))).sum())
        d.rectangle([x_at(lo), top, x_at(hi), top + ph], fill=BIN_COLOURS[name])
        label = f"{name} {int(lo * 100)}-{int(hi * 100)} %: {n} ({100 * n / total:.1f} %)"
        d.text((x_at(lo) + 3, top - 14), label, fill=(0, 0, 0), font=font)
    for i, n in enumerate(hist):
        if n:
            y = top + ph - n / ymax * ph
            d.rectangle([x_at(i * step) + 1, y, x_at((i + 1) * step) - 1, top + ph], fill=(60, 90, 160))
    for f in (OCCLUSION_BINS[1][1], OCCLUSION_BINS[2][1]):
        d.line([x_at(f), top, x_at(f), top + ph], fill=(200, 0, 0), width=2)
    d.line([left, top + ph, left + pw, top + ph], fill=(0, 0, 0))
    d.line([left, top, left, top + ph], fill=(0, 0, 0))
    for t in range(0, 101, 10):
        d.line([x_at(t / 100), top + ph, x_at(t / 100), top + ph + 4], fill=(0, 0, 0))
        d.text((x_at(t / 100) - 8, top + ph + 6), f"{t}", fill=(0, 0, 0), font=font)
    for t in sorted({0, ymax // 2, ymax}):
        y = top + ph - t / ymax * ph
        d.text((4, y - 6), f"{t}", fill=(0, 0, 0), font=font)
    d.text((left, height - 14), f"occlusion rate, % of the amodal area ({len(r)} instances)",
           fill=(0, 0, 0), font=font)
    d.text((left, 4), "Occlusion-rate distribution", fill=(0, 0, 0), font=font)
    return img


def write_pictures(view: DatasetView, out_dir: str, sheet_max: int = 48, sheet_columns: int = 4) -> dict:
    """Write ``overlays/<split>_<id>.png`` per image, ``contact_sheet.png`` and ``occlusion_histogram.png``.

    Images whose photo cannot be read are skipped (the file check reports them); masks that
    do not decode are left out of the overlay (the mask check reports them). The contact
    sheet shows the first ``sheet_max`` overlays.

    Returns:
        {"overlays": [paths], "contact_sheet": path or None, "histogram": path}.
    """
    os.makedirs(os.path.join(out_dir, "overlays"), exist_ok=True)
    overlays, thumbs, rates = [], [], []
    for split in view.splits:
        for im, anns in view.image_annotations(split):
            rates += [float(a["occlude_rate"]) for a in anns if isinstance(a.get("occlude_rate"), (int, float))]
            try:
                with Image.open(os.path.join(view.root, im.get("file_name", ""))) as photo:
                    rgb = np.asarray(photo.convert("RGB"))
            except (OSError, ValueError):
                continue
            instances = []
            for a in sorted(anns, key=lambda a: -a.get("order", 0) if isinstance(a.get("order"), int) else 0):
                amodal, _ = decode_checked(a.get("segmentation"), rgb.shape[0], rgb.shape[1])
                visible, _ = decode_checked(a.get("visible_mask"), rgb.shape[0], rgb.shape[1])
                if amodal is not None and visible is not None:
                    instances.append((a.get("id"), amodal, visible))
            pic = overlay_image(rgb, instances, title=f"{split} {im.get('id')}: {len(anns)} objects")
            path = os.path.join(out_dir, "overlays", f"{split}_{int(im.get('id', 0)):06d}.png")
            pic.save(path)
            overlays.append(path)
            if len(thumbs) < sheet_max:
                thumbs.append(pic)
    sheet = None
    if thumbs:
        sheet = os.path.join(out_dir, "contact_sheet.png")
        contact_sheet(thumbs, columns=sheet_columns).save(sheet, optimize=True)
    hist = os.path.join(out_dir, "occlusion_histogram.png")
    occlusion_histogram(rates).save(hist)
    return {"overlays": overlays, "contact_sheet": sheet, "histogram": hist}
