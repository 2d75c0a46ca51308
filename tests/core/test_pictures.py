"""The check's pictures stay legible: ids written at the size they are shown, labels apart, the
histogram's legend clear of its bars."""

import numpy as np
from PIL import Image, ImageDraw

from pipeline.core.checks.pictures import (draw_labels, font, label_point, label_size, occlusion_histogram, overlay_image,
                                    text_height)


def _scene(h=480, w=640):
    rgb = np.full((h, w, 3), 120, np.uint8)
    masks = []
    for k in range(6):  # six overlapping boxes whose centres are a few pixels apart
        a = np.zeros((h, w), bool)
        a[200 + 4 * k:280 + 4 * k, 280 + 6 * k:360 + 6 * k] = True
        masks.append(a)
    instances = []
    for k, a in enumerate(masks):
        visible = a & ~np.any(masks[k + 1:], axis=0) if k + 1 < len(masks) else a
        instances.append((1001 + k, a, visible))
    return rgb, instances


def test_labels_never_cover_each_other():
    img = Image.new("RGB", (200, 100))
    draw = ImageDraw.Draw(img)
    boxes = draw_labels(draw, [(str(1000 + i), (100, 50), (255, 0, 0)) for i in range(5)], font(12), (0, 0, 200, 100))
    for i, a in enumerate(boxes):
        for b in boxes[i + 1:]:
            assert not (a[0] < b[2] and b[0] < a[2] and a[1] < b[3] and b[1] < a[3]), (a, b)


def test_a_thumbnail_writes_its_ids_at_a_legible_size():
    """The contact sheet's thumbnails are drawn at their own width, so their ids keep a 10 px font
    (scaling a 640 px overlay with 13 px ids to 256 px left them 5 px tall)."""
    rgb, instances = _scene()
    thumb = overlay_image(rgb, instances, title="train 1: 6 objects", width=320)
    assert thumb.width == 320
    assert label_size(thumb.width) >= 10
    assert text_height(ImageDraw.Draw(thumb), font(label_size(thumb.width))) >= 7
    pix = np.asarray(thumb)
    assert np.all(pix > 200, axis=2).sum() > 6 * 20, "white id text drawn at thumbnail size"


def test_a_label_sits_on_its_mask_even_when_the_mask_is_concave():
    ring = np.zeros((60, 60), bool)
    ring[10:50, 10:50] = True
    ring[20:40, 20:40] = False  # the centroid (29.5, 29.5) is outside the mask
    x, y = label_point(ring)
    assert ring[int(y), int(x)]


def test_histogram_legend_is_clear_of_the_bars():
    hist = np.asarray(occlusion_histogram([0.0] * 40 + [0.3] * 5 + [0.9], width=640, height=360))
    bar = np.all(hist == (60, 90, 160), axis=2)
    rows = np.nonzero(bar.any(axis=1))[0]
    dark_text = np.all(hist < 60, axis=2) & ~bar
    dark_text[:, :60] = False  # the y axis and its numbers
    legend_rows = np.nonzero(dark_text[:rows.min()].any(axis=1))[0]
    assert len(legend_rows) > 0, "a title and legend above the plot"
    assert legend_rows.max() + 4 < rows.min(), "the tallest bar stops below the legend"
