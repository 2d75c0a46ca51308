"""The one-render amodal method against the per-object reference, on the same scene."""

import numpy as np
import pytest

from support import ROOT

pytestmark = [pytest.mark.blender, pytest.mark.slow]


def iou(a, b):
    union = (a | b).sum()
    return 1.0 if union == 0 else (a & b).sum() / union


@pytest.mark.parametrize("count, seed", [((10, 12), 6), ((16, 18), 4)])
def test_single_pass_amodal_masks_match_one_render_per_object(bpy_module, count, seed):
    from pipeline.blender.passes import render_amodal
    from pipeline.blender.physics import simulate_drop
    from pipeline.blender.scene import build_scene
    from pipeline.core.config.config import load_preset
    from pipeline.core.scene.plan import plan_images
    from pipeline.core.scene.sampling import sample_scene
    from pipeline.generate import load_libraries

    bpy_module.ops.wm.read_factory_settings(use_empty=True)
    cfg = load_preset(f"{ROOT}/presets/quick.toml").replace(
        objects={"count": list(count)}, output={"seed": seed}, camera={"width_px": 160, "height_px": 120})
    job = plan_images(cfg)[0]
    spec = sample_scene(cfg, load_libraries(cfg)["train"], job.image_id, job.split, job.seed)
    built = build_scene(spec, bpy_module.context.scene)
    simulate_drop(built, spec, cfg.physics)
    keys_fast, fast = render_amodal(built, cfg.render, "single_pass")
    keys_ref, ref = render_amodal(built, cfg.render, "per_object")
    assert keys_fast == keys_ref and len(keys_fast) >= count[0] - 2
    overlap = 0
    for k, a, b in zip(keys_fast, fast, ref):
        assert b.any(), f"object {k} is not in view"
        score = iou(a, b)
        assert score >= 0.99, f"object {k}: IoU {score:.4f}"
        overlap += int((b & (ref.sum(0) > 1)).any())
    assert overlap >= 2  # the scene really has objects overlapping each other
    # The photoreal scene is left as it was: materials and hidden flags restored.
    assert all(not ob.data.materials[0].name.startswith("amodal_") for ob in built.objects.values())
    assert not any(ob.hide_render for ob in built.statics)
