"""The Render Preview overlay, pure numpy."""

import numpy as np

from blender_addon.overlay import compose_overlay, object_colors, outline
from pipeline.core.masks import derive_masks


def test_outline_is_the_inner_boundary():
    mask = np.zeros((7, 9), bool)
    mask[1:6, 2:8] = True
    ring = outline(mask)
    inner = np.zeros_like(mask)
    inner[2:5, 3:7] = True
    np.testing.assert_array_equal(ring, mask & ~inner)
    full = np.ones((3, 3), bool)
    assert outline(full).sum() == 8  # the image border counts as outside


def test_overlay_marks_visible_occluded_and_amodal_outline():
    h, w = 20, 30
    rgb = np.full((h, w, 3), 100, np.uint8)
    ids = np.zeros((h, w), np.int32)
    back = np.zeros((h, w), bool)
    back[2:18, 2:20] = True  # object 1, partly behind object 2
    front = np.zeros((h, w), bool)
    front[5:15, 10:28] = True
    ids[back] = 1
    ids[front] = 2
    masks = derive_masks(ids, np.stack([back, front]), [1, 2])
    out = compose_overlay(rgb, masks)
    c1, c2 = object_colors(2).astype(int)
    assert out.shape == rgb.shape and out.dtype == np.uint8
    np.testing.assert_array_equal(out[0, 0], [50, 50, 50])  # background: dimmed
    np.testing.assert_array_equal(out[back & ~outline(back) & ~front][0], np.rint(0.25 * 100 + 0.5 * c1))
    hidden = masks[0].occluded & ~outline(back) & ~outline(front)
    values = {tuple(v) for v in out[hidden]}
    assert len(values) == 2  # stripes: object 1's colour over object 2's visible tint, and the tint alone
    np.testing.assert_array_equal(out[outline(back) & ~outline(front)], np.tile(c1, (int((outline(back) & ~outline(front)).sum()), 1)))
    np.testing.assert_array_equal(out[outline(front)], np.tile(c2, (int(outline(front).sum()), 1)))
