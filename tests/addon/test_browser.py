"""The dataset browser under the bpy module, on a dataset the batch command rendered."""

import os

import numpy as np
import pytest


@pytest.mark.slow
def test_browser_steps_through_a_dataset_with_its_facts_and_layers(addon, bpy_module, quick_dataset):
    from pycocotools.coco import COCO

    bpy = bpy_module
    ops, session = bpy.ops.amodal, bpy.context.scene.amodal_session
    assert not ops.browse_step.poll()  # nothing open yet
    assert bpy.ops.amodal.browse_open(directory=str(quick_dataset)) == {"FINISHED"}
    ds = addon.browser_state.browsed()
    cocos = {s: COCO(os.path.join(quick_dataset, "annotations", f"{s}.json")) for s in ("train", "val")}
    order = [(s, i) for s in ("train", "val") for i in sorted(cocos[s].getImgIds())]
    assert len(ds) == len(order) == 3

    seen = []
    for n in range(len(order) + 1):  # once round, back to the first
        split, img_id = order[n % len(order)]
        assert session.browse_index == n % len(order) + 1
        assert ds.title(session.browse_index - 1).startswith(f"{split} image {img_id}:")
        coco = cocos[split]
        anns = coco.loadAnns(coco.getAnnIds(imgIds=[img_id]))
        facts = sorted((i.id, i.category, i.occlusion_rate, list(i.occluders))
                       for i in ds.instances(session.browse_index - 1))
        assert facts == sorted((a["id"], coco.cats[a["category_id"]]["name"], a["occlude_rate"], a["occluded_by"])
                               for a in anns)
        img = bpy.data.images[addon.preview.BROWSER_IMAGE]
        w, h = img.size
        pixels = np.array(img.pixels[:]).reshape(h, w, 4)[::-1, :, :3]
        seen.append(pixels)
        assert bpy.ops.amodal.browse_step(step=1) == {"FINISHED"}
    assert not np.allclose(seen[0], seen[1])  # a different image
    np.testing.assert_allclose(seen[0], seen[-1])  # wrapped round

    everything = np.array(bpy.data.images[addon.preview.BROWSER_IMAGE].pixels[:])
    session.browse_layers = {"visible"}  # the picture is redrawn with fewer layers
    fewer = np.array(bpy.data.images[addon.preview.BROWSER_IMAGE].pixels[:])
    assert everything.shape == fewer.shape and not np.allclose(everything, fewer)


def test_browser_refuses_a_folder_that_is_no_dataset(addon, bpy_module, tmp_path):
    with pytest.raises(RuntimeError, match="not a dataset folder"):
        bpy_module.ops.amodal.browse_open(directory=str(tmp_path))
