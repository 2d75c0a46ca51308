"""Overlays: one painter (pipeline/core/checks/pictures.py) for pipeline.check, Render Preview and the browser,
and hidden parts stay visible (hatching drawn over the occluder, not under it)."""

import os

import numpy as np
import pytest

from blender_addon.overlay import compose_overlay
from pipeline.core.annotation.masks import derive_masks
from pipeline.core.checks import pictures


def _two_objects(h=20, w=30):
    rgb = np.full((h, w, 3), 100, np.uint8)
    ids = np.zeros((h, w), np.int32)
    back = np.zeros((h, w), bool)
    back[2:18, 2:20] = True  # object 1, partly behind object 2
    front = np.zeros((h, w), bool)
    front[5:15, 10:28] = True
    ids[back] = 1
    ids[front] = 2
    return rgb, back, front, derive_masks(ids, np.stack([back, front]), [1, 2])


def _up(mask, s):
    return np.repeat(np.repeat(mask, s, 0), s, 1)


def test_hidden_part_is_hatched_over_the_occluder_and_outlined():
    rgb, back, front, masks = _two_objects()
    pic = pictures.overlay_pixels(rgb, [(1, back, back & ~front), (2, front, front)], scale=4)
    c1, c2 = (np.array(pictures.instance_colour(k)) for k in (0, 1))
    ring1, ring2 = pictures.outline(_up(back, 4)), pictures.outline(_up(front, 4))
    hidden = _up(back & front, 4) & ~ring1 & ~ring2
    strokes = np.all(pic[hidden] == c1, axis=1).mean()
    assert strokes > 0.15, f"only {strokes:.1%} of the hidden part carries object 1's hatching"
    assert np.all(pic[ring1 & ~ring2] == c1)  # the amodal outline, over the front object too
    visible_front = _up(front, 4) & ~hidden & ~_up(back, 4)
    assert not np.any(np.all(pic[visible_front] == c1, axis=1))  # no hatching where nothing is hidden
    # The front object's own tint still shows between the strokes.
    tint = np.rint(0.45 * 100 + 0.55 * c2)
    assert np.all(pic[hidden] == tint, axis=1).mean() > 0.3


def test_layers_can_be_chosen_and_bad_ones_are_errors():
    rgb, back, front, _ = _two_objects()
    inst = [(1, back, back & ~front), (2, front, front)]
    c1 = np.array(pictures.instance_colour(0))
    only_visible = pictures.overlay_pixels(rgb, inst, 2, layers=("visible",))
    assert not np.all(only_visible[_up(back & front, 2)] == c1, axis=1).any()
    only_occluded = pictures.overlay_pixels(rgb, inst, 2, layers=("occluded",))
    assert np.all(only_occluded[_up(back & front, 2)] == c1, axis=1).mean() > 0.15
    assert np.all(only_occluded[~_up(back & front, 2)] == 75)  # nothing else drawn
    with pytest.raises(ValueError, match="unknown overlay layers"):
        pictures.overlay_pixels(rgb, inst, layers=("hidden",))


def test_the_add_on_shows_the_check_s_picture():
    rgb, back, front, masks = _two_objects()
    mine = compose_overlay(rgb, masks, ids=[1, 2], min_width=120)
    theirs = np.asarray(pictures.overlay_image(rgb, [(1, back, back & ~front), (2, front, front)], min_width=120))
    np.testing.assert_array_equal(mine, theirs)


@pytest.mark.slow
def test_check_pictures_mark_occluded_pixels_visibly(quick_dataset, tmp_path):
    """On a rendered dataset: in pipeline.check's overlays, most occluded instances' hidden parts carry
    their colour (before the fix, 0-0.1 % of occluded pixels did)."""
    from PIL import Image
    from pycocotools import mask as mask_utils

    from pipeline.core.checks.checks import load_dataset

    view = load_dataset(str(quick_dataset))
    out = pictures.write_pictures(view, str(tmp_path))
    marked, total = 0, 0
    for split in view.splits:
        for im, anns in view.image_annotations(split):
            path = os.path.join(tmp_path, "overlays", f"{split}_{int(im['id']):06d}.png")
            with Image.open(path) as pic:
                pix = np.asarray(pic.convert("RGB"))
            s = pix.shape[1] // im["width"]
            pix = pix[pix.shape[0] - im["height"] * s:]  # below the title bar
            drawn = sorted(anns, key=lambda a: -a["order"])  # write_pictures' colour order
            for k, a in enumerate(drawn):
                occluded = mask_utils.decode(a["occluded_mask"]).astype(bool)
                if occluded.sum() < 20:
                    continue
                colour = np.array(pictures.instance_colour(k))
                region = _up(occluded, s)
                hit = np.all(pix[region] == colour, axis=1)
                marked, total = marked + int(hit.sum()), total + int(region.sum())
    assert total > 0, "the quick dataset has no occluded instance to look at"
    assert marked / total > 0.15, f"only {marked / total:.1%} of occluded pixels are marked"
