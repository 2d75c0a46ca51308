"""Printed labels and camera effects change the pixels and nothing else: with both off the
same run gives byte-identical annotations, depth and meshes."""

import json
import os

import pytest

from support import TINY, render_cli

pytestmark = [pytest.mark.blender]


def _records(root):
    out = {}
    for split in ("train", "val"):
        folder = os.path.join(root, "records", split)
        for name in sorted(os.listdir(folder)):
            with open(os.path.join(folder, name)) as fh:
                out[(split, name)] = json.load(fh)
    return out


@pytest.mark.slow
def test_labels_and_camera_effects_leave_masks_and_annotations_as_the_geometry_gives(tiny_dataset, tmp_path):
    plain = tmp_path / "plain"
    proc = render_cli(plain, *TINY, "--set", "objects.labels=false", "--set", "sensor.enabled=false")
    assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-2000:]
    looks, bare = _records(tiny_dataset), _records(plain)
    assert sorted(looks) == sorted(bare)
    rgb_differs = 0
    for key in looks:
        a, b = looks[key], bare[key]
        assert a["annotations"] == b["annotations"], key
        ia, ib = dict(a["image"]), dict(b["image"])
        sa, sb = ia.pop("sha256"), ib.pop("sha256")
        assert ia == ib, key
        rgb = ia["file_name"]
        assert {k: v for k, v in sa.items() if k != rgb} == {k: v for k, v in sb.items() if k != rgb}
        rgb_differs += sa[rgb] != sb[rgb]
    assert rgb_differs == len(looks)  # the looks did change every image


def test_labels_stay_unpacked_in_batch_and_build_scene_packs_them(bpy_module):
    """Packing a label (PNG-compressing it) costs about a second: the batch path skips it, and
    Build Scene's path packs them so that a saved .blend keeps its labels."""
    from pipeline.core.config.config import SceneConfig
    from pipeline.core.scene.plan import plan_images
    from pipeline.generate import build_and_drop, load_libraries

    cfg = SceneConfig().replace(objects={"families": ["can", "box"], "count": [3, 3], "models_per_family": 1},
                                physics={"max_frames": 20}, lighting={"hdris": []},
                                output={"num_train": 1, "num_val": 0})
    libraries, job = load_libraries(cfg), plan_images(cfg)[0]
    scene = bpy_module.context.scene

    def label_images():
        return [img for img in bpy_module.data.images if img.name.endswith(("_label", "_top"))
                or "_label." in img.name or "_top." in img.name]

    build_and_drop(cfg, libraries, job, scene)
    assert label_images() and all(img.packed_file is None for img in label_images())
    build_and_drop(cfg, libraries, job, scene, pack_images=True)
    assert label_images() and all(img.packed_file is not None for img in label_images())
