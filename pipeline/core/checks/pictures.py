"""Pictures of a dataset for a look at a glance: mask overlays, a contact sheet, an occlusion histogram.

Drawn with Pillow alone (no matplotlib), so the checker runs wherever the core runs.
"""

from __future__ import annotations

import colorsys
import os

import numpy as np
from PIL import Image, ImageDraw, ImageFont

from ..annotation.occlusion import OCCLUSION_BINS
from ..annotation.rle import decode_checked
from ..folder.dataset import DatasetView

__all__ = ["LAYERS", "instance_colour", "overlay_pixels", "overlay_image", "outline", "font", "label_size",
           "label_point", "draw_labels", "text_height", "text_left_middle", "contact_sheet", "tile_grid",
           "save_picture", "occlusion_histogram", "occlusion_share_bars",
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


def font(size: int) -> ImageFont.ImageFont:
    """Pillow's own scalable font (Aileron, Pillow 10.1+ with FreeType) at ``size`` px, else its
    fixed bitmap font: nothing is read from the system, so pictures look the same everywhere."""
    try:
        return ImageFont.load_default(size=size)
    except (TypeError, ImportError, OSError):  # an older Pillow, or one built without FreeType
        return ImageFont.load_default()


def label_size(width: int) -> int:
    """Label font size, px, for a picture ``width`` px wide: 10 px up to 500 px, 13 px at 640."""
    return int(min(16, max(10, round(width / 50))))


def text_height(draw: ImageDraw.ImageDraw, fnt) -> int:
    """Height, px, of a line of digits and capitals in ``fnt``."""
    x0, y0, x1, y1 = draw.textbbox((0, 0), "0123456789Ag", font=fnt)
    return y1 - y0


def text_left_middle(draw: ImageDraw.ImageDraw, xy, text: str, fnt, fill) -> None:
    """``text`` starting at x = xy[0], centred vertically on y = xy[1] (any Pillow font)."""
    x0, y0, x1, y1 = draw.textbbox((0, 0), text, font=fnt)
    draw.text((xy[0] - x0, round(xy[1] - (y1 + y0) / 2)), text, fill=fill, font=fnt)


def _label_box(draw: ImageDraw.ImageDraw, xy, text: str, fnt) -> tuple:
    x0, y0, x1, y1 = draw.textbbox((0, 0), text, font=fnt)
    w, h = x1 - x0 + 6, y1 - y0 + 4
    x, y = round(xy[0] - w / 2), round(xy[1] - h / 2)
    return x, y, x + w, y + h, x0, y0


def _overlaps(a, b) -> bool:
    return a[0] < b[2] and b[0] < a[2] and a[1] < b[3] and b[1] < a[3]


def draw_labels(draw: ImageDraw.ImageDraw, labels: list, fnt, bounds: tuple) -> list[tuple]:
    """White text on a small dark box, edged in the instance's colour, per ``(text, (x, y), colour)``:
    centred on (x, y) or, where that box would cover one drawn before, on the nearest free
    spot one or two box heights away, inside ``bounds`` (x0, y0, x1, y1). Returns the boxes
    drawn, (x0, y0, x1, y1) exclusive."""
    placed = []
    for text, (x, y), colour in labels:
        box = _label_box(draw, (x, y), text, fnt)
        h = box[3] - box[1]
        for dx, dy in ((0, 0), (0, -h), (0, h), (-h, 0), (h, 0), (0, -2 * h), (0, 2 * h)):
            cand = (box[0] + dx, box[1] + dy, box[2] + dx, box[3] + dy)
            inside = cand[0] >= bounds[0] and cand[1] >= bounds[1] and cand[2] <= bounds[2] and cand[3] <= bounds[3]
            if inside and not any(_overlaps(cand, q) for q in placed):
                break
        else:
            cand = box[:4]
        placed.append(cand)
        draw.rectangle([cand[0], cand[1], cand[2] - 1, cand[3] - 1], fill=(20, 20, 20), outline=colour)
        draw.text((cand[0] + 3 - box[4], cand[1] + 2 - box[5]), text, fill=(255, 255, 255), font=fnt)
    return placed


def label_point(mask: np.ndarray) -> tuple[float, float] | None:
    """(x, y) pixel centre for a mask's label: its pixel nearest to its centroid, so the label
    sits on the object even where the mask is concave or in pieces; None for an empty mask."""
    ys, xs = np.nonzero(mask)
    if not len(xs):
        return None
    i = int(np.argmin((xs - xs.mean()) ** 2 + (ys - ys.mean()) ** 2))
    return xs[i] + 0.5, ys[i] + 0.5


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
                  min_width: int = 384, title: str = "", layers=LAYERS, width: int | None = None) -> Image.Image:
    """One image with its masks drawn over it (see ``overlay_pixels``), ids written at the visible parts.

    Args:
        rgb: (H, W, 3) uint8 photo.
        instances: (annotation id, amodal (H, W) bool, visible (H, W) bool) per instance.
        min_width: the picture is enlarged by a whole factor until it is at least this wide, px.
        title: caption written in a bar above the picture.
        layers: which of ``LAYERS`` to draw.
        width: resize the painted picture to this width (a contact sheet's thumbnail) before the
            ids and title are written, so they stay legible at any size; None keeps it.

    Returns:
        RGB image of size (W * s, H * s + bar), or (width, H * width / W + bar).
    """
    h, w = rgb.shape[:2]
    s = max(1, -(-min_width // w))
    painted = Image.fromarray(overlay_pixels(rgb, instances, s, layers))
    f = float(s)
    if width is not None and width != painted.width:
        painted = painted.resize((width, max(1, round(h * s * width / painted.width))), Image.LANCZOS)
        f = width / w
    fnt = font(label_size(painted.width))
    img0 = Image.new("RGB", (1, 1))
    bar = text_height(ImageDraw.Draw(img0), fnt) + 8 if title else 0
    img = Image.new("RGB", (painted.width, painted.height + bar), (32, 32, 32))
    img.paste(painted, (0, bar))
    draw = ImageDraw.Draw(img)
    if title:
        text_left_middle(draw, (4, bar / 2), title, fnt, (235, 235, 235))
    labels = []
    for k, (ann_id, amodal, visible) in enumerate(instances):
        point = label_point(visible) or label_point(amodal)
        if point is not None:
            labels.append((str(ann_id), (point[0] * f, point[1] * f + bar), instance_colour(k)))
    draw_labels(draw, labels, fnt, (0, bar, img.width, img.height))
    return img


def contact_sheet(images: list[Image.Image], columns: int = 4, thumb_width: int = 384) -> Image.Image:
    """``images`` in a grid, ``columns`` wide, each scaled to ``thumb_width`` px (pass thumbnails
    drawn at that width, ``overlay_image(..., width=thumb_width)``, for legible labels)."""
    if not images:
        raise ValueError("contact_sheet needs at least one image")
    thumbs = [im if im.width == thumb_width else
              im.resize((thumb_width, max(1, round(im.height * thumb_width / im.width))), Image.LANCZOS)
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


def _nice_ceiling(n: int) -> int:
    """The smallest of 1, 2, 5 x 10^k at least ``n`` (the histogram's y-axis top)."""
    k = 1
    while True:
        for m in (1, 2, 5):
            if m * k >= n:
                return m * k
        k *= 10


def occlusion_histogram(rates: list[float], width: int = 640, height: int = 360, step: float = 0.05) -> Image.Image:
    """Histogram of occlusion rates (fractions in [0, 1]) with the paper's low/medium/high bins shaded.

    A legend row above the plot gives each bin's instance count and share; bars are ``step``
    wide, and the y axis runs to a round number above the tallest bar, so no bar reaches
    the legend.
    """
    img = Image.new("RGB", (width, height), (255, 255, 255))
    d = ImageDraw.Draw(img)
    fnt = font(11)
    th = text_height(d, fnt)
    ymax_label = "0000"
    left = 10 + d.textbbox((0, 0), ymax_label, font=fnt)[2]
    right, top = 16, 6 + th + 8 + th + 10  # title, legend, gap
    bottom = 8 + th + 6 + th + 6  # ticks, tick labels, axis title
    pw, ph = width - left - right, height - top - bottom
    nbars = int(round(1 / step))
    r = np.clip(np.asarray(rates, float), 0.0, 1.0)
    hist = np.bincount(np.minimum((r / step).astype(int), nbars - 1), minlength=nbars) if len(r) else np.zeros(nbars, int)
    ymax = _nice_ceiling(max(1, int(hist.max()) + 1))

    def x_at(f):
        return left + f * pw

    text_left_middle(d, (left, 6 + th / 2), "Occlusion-rate distribution", fnt, (0, 0, 0))
    total = max(1, len(r))
    legend_y, x = 6 + th + 8 + th / 2, left
    for name, lo, hi in OCCLUSION_BINS:
        n = int(((r >= lo) & ((r < hi) | (hi == OCCLUSION_BINS[-1][2]))).sum())
        d.rectangle([x_at(lo), top, x_at(hi), top + ph], fill=BIN_COLOURS[name])
        label = f"{name} {int(lo * 100)}-{int(hi * 100)} %: {n} ({100 * n / total:.1f} %)"
        d.rectangle([x, legend_y - th / 2, x + th, legend_y + th / 2], fill=BIN_COLOURS[name], outline=(120, 120, 120))
        text_left_middle(d, (x + th + 5, legend_y), label, fnt, (0, 0, 0))
        x += th + 5 + d.textbbox((0, 0), label, font=fnt)[2] + 18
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
        tw = d.textbbox((0, 0), f"{t}", font=fnt)[2]
        text_left_middle(d, (x_at(t / 100) - tw / 2, top + ph + 8 + th / 2), f"{t}", fnt, (0, 0, 0))
    for t in (0, ymax // 2, ymax):
        y = top + ph - t / ymax * ph
        d.line([left - 4, y, left, y], fill=(0, 0, 0))
        tw = d.textbbox((0, 0), f"{t}", font=fnt)[2]
        text_left_middle(d, (left - 6 - tw, y), f"{t}", fnt, (0, 0, 0))
    text_left_middle(d, (left, height - 6 - th / 2), f"occlusion rate, % of the amodal area ({len(r)} instances)",
                     fnt, (0, 0, 0))
    return img


def occlusion_share_bars(panels: list, width: int = 900, height: int = 300) -> Image.Image:
    """Occlusion shares side by side: one panel per ``(title, {label: (low, medium, high) %})``,
    each bin a group of bars, one per label in order (e.g. target, untargeted, reached), the
    bins shaded as in :func:`occlusion_histogram` and each bar labelled with its share."""
    img = Image.new("RGB", (width, height), (255, 255, 255))
    d = ImageDraw.Draw(img)
    fnt = font(11)
    th = text_height(d, fnt)
    shades = [(150, 150, 150), (90, 120, 190), (30, 50, 110)]
    labels = list(panels[0][1]) if panels else []
    x = 10
    for label, shade in zip(labels, shades):  # legend
        d.rectangle([x, 6, x + th, 6 + th], fill=shade)
        text_left_middle(d, (x + th + 5, 6 + th / 2), label, fnt, (0, 0, 0))
        x += th + 5 + d.textbbox((0, 0), label, font=fnt)[2] + 18
    top, bottom, gap = 6 + th + 10 + th + 6, 8 + th + 6, 18
    pw = (width - 10 - gap * (len(panels) - 1) - 10) / max(len(panels), 1)
    ph = height - top - bottom
    for p, (title, rows) in enumerate(panels):
        left = 10 + p * (pw + gap)
        text_left_middle(d, (left, top - th / 2 - 4), title, fnt, (0, 0, 0))
        gw = pw / len(OCCLUSION_BINS)
        for b, (name, _, _) in enumerate(OCCLUSION_BINS):
            g0 = left + b * gw
            d.rectangle([g0, top, g0 + gw, top + ph], fill=BIN_COLOURS[name])
            bw = (gw - 12) / max(len(rows), 1)
            for k, (label, shares) in enumerate(rows.items()):
                v = float(shares[b])
                x0 = g0 + 6 + k * bw
                y = top + ph - v / 100.0 * ph
                d.rectangle([x0 + 1, y, x0 + bw - 1, top + ph], fill=shades[k % len(shades)])
                text = f"{v:.0f}"
                tw = d.textbbox((0, 0), text, font=fnt)[2]
                text_left_middle(d, (x0 + bw / 2 - tw / 2, max(top + th / 2, y - th / 2 - 2)), text, fnt, (0, 0, 0))
            tw = d.textbbox((0, 0), name, font=fnt)[2]
            text_left_middle(d, (g0 + gw / 2 - tw / 2, top + ph + 6 + th / 2), name, fnt, (0, 0, 0))
        d.line([left, top + ph, left + pw, top + ph], fill=(0, 0, 0))
    return img


def write_pictures(view: DatasetView, out_dir: str, sheet_max: int = 48, sheet_columns: int = 4,
                   thumb_width: int = 384) -> dict:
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
            title = f"{split} {im.get('id')}: {len(anns)} objects"
            path = os.path.join(out_dir, "overlays", f"{split}_{int(im.get('id', 0)):06d}.png")
            overlay_image(rgb, instances, title=title).save(path)
            overlays.append(path)
            if len(thumbs) < sheet_max:
                thumbs.append(overlay_image(rgb, instances, title=title, width=thumb_width))
    sheet = None
    if thumbs:
        sheet = os.path.join(out_dir, "contact_sheet.png")
        contact_sheet(thumbs, columns=sheet_columns, thumb_width=thumb_width).save(sheet, optimize=True)
    hist = os.path.join(out_dir, "occlusion_histogram.png")
    occlusion_histogram(rates).save(hist)
    return {"overlays": overlays, "contact_sheet": sheet, "histogram": hist}
