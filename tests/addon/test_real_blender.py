"""The extension in a real Blender program: install the zip, enable it, generate a dataset, draw the panel."""

import json
import os
import shutil
import subprocess
import uuid

import numpy as np
import pytest

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

MODULE = "bl_ext.user_default.amodal_studio"
ENABLE = (f"import addon_utils, bpy; assert addon_utils.enable({MODULE!r}, default_set=True, handle_error=None); "
          "assert hasattr(bpy.types, 'VIEW3D_PT_amodal_studio'), 'panel not registered'")
HERE = os.path.relpath(os.path.dirname(os.path.abspath(__file__)), ROOT)


def _site_packages(user_dir):
    lib = os.path.join(user_dir, "extensions", ".local", "lib")
    return [os.path.join(lib, v, "site-packages") for v in os.listdir(lib)] if os.path.isdir(lib) else []


def check_dataset(folder, split="train", size=(64, 48)):
    """The checks a training script relies on: COCO loads, masks decode, visible inside amodal."""
    from PIL import Image
    from pycocotools import mask as mask_utils
    from pycocotools.coco import COCO

    coco = COCO(os.path.join(folder, "annotations", f"{split}.json"))
    assert coco.getImgIds() and coco.getAnnIds()
    for img in coco.loadImgs(coco.getImgIds()):
        with Image.open(os.path.join(folder, img["file_name"])) as im:
            assert im.size == size == (img["width"], img["height"])
        for ann in coco.loadAnns(coco.getAnnIds(imgIds=img["id"])):
            amodal = coco.annToMask(ann).astype(bool)
            visible = mask_utils.decode(ann["visible_mask"]).astype(bool)
            assert amodal.shape == visible.shape == (size[1], size[0])
            assert visible.any() and not (visible & ~amodal).any()
            assert int(amodal.sum()) == ann["area"]


@pytest.mark.slow
def test_installed_extension_generates_a_dataset_in_blender_b(real_blender, install_extension, scratch):
    user = os.path.join(scratch, "user")
    env = install_extension(user)
    out, result_path = os.path.join(scratch, "dataset"), os.path.join(scratch, "result.json")
    proc = subprocess.run([*real_blender, "-b", "--python-exit-code", "1", "--python-expr", ENABLE,
                           "--python", os.path.join(HERE, "real_blender_generate.py"), "--", out, result_path,
                           "--num", "1", "--set", "camera.width_px=64", "--set", "camera.height_px=48"],
                          cwd=ROOT, env=env, capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    with open(result_path) as fh:
        result = json.load(fh)
    log = "\n".join(line for line in result["lines"] if not line.startswith("Fra:"))[-4000:]
    assert result["argv"][1:6] == ["-b", "--python-exit-code", "1", "--python", result["argv"][5]]
    assert result["argv"][5].endswith(os.path.join("amodal_studio", "pipeline", "render.py"))
    assert result["state"] == "done" and (result["done"], result["total"]) == (1, 1), \
        log + "\n(missing modules mid-run mean the batch command uninstalled the extension's wheels)"
    check_dataset(out)
    # The batch command must leave the extension's wheels installed for the next run.
    assert any(os.path.isdir(os.path.join(p, "trimesh")) for p in _site_packages(user)), \
        "the batch command uninstalled the extension's wheels"


@pytest.fixture(scope="module")
def gui_session(real_blender, install_extension):
    """One GUI session under Xvfb running gui_session.py; returns what it recorded and its files."""
    scratch = os.path.join(ROOT, "build", "tests-addon", "gui-" + uuid.uuid4().hex[:8])
    os.makedirs(scratch)
    env = install_extension(os.path.join(scratch, "user"))
    blend = os.path.join(scratch, "start.blend")  # opening a file skips the splash screen
    subprocess.run([*real_blender, "-b", "--factory-startup", "--python-expr",
                    f"import bpy; bpy.ops.wm.save_as_mainfile(filepath={blend!r})"],
                   cwd=ROOT, env=env, check=True, capture_output=True, timeout=120)
    marker, dataset, shot = (os.path.join(scratch, n) for n in ("marker.json", "dataset", "panel.png"))
    env.update(AMODAL_GUI_MARKER=marker, AMODAL_GUI_DATASET=dataset, AMODAL_GUI_PREVIEW="1")
    proc = subprocess.run([*real_blender, "--gui-shot", os.path.relpath(shot, ROOT), "40", "--enable-event-simulate",
                           os.path.relpath(blend, ROOT), "--python", os.path.join(HERE, "gui_session.py")],
                          cwd=ROOT, env=env, capture_output=True, text=True, timeout=300)
    assert os.path.isfile(marker), proc.stdout[-3000:] + proc.stderr[-3000:]
    with open(marker) as fh:
        seen = json.load(fh)
    yield {"seen": seen, "dataset": dataset, "shot": shot}
    shutil.rmtree(scratch, ignore_errors=True)


@pytest.mark.slow
def test_panel_is_registered_and_drawn_in_the_gui(gui_session):
    seen = gui_session["seen"]
    assert not seen["errors"], seen["errors"]
    assert seen["panel"] == "VIEW3D_PT_amodal_studio" and seen["category"] == "Amodal" and seen["draws"] >= 1
    assert seen["built_objects"] >= 6  # Build Scene ran in the GUI
    assert {"setup", "arrange", "build", "generate"} <= set(seen["steps"])

    from PIL import Image

    with Image.open(gui_session["shot"]) as im:
        pixels = np.asarray(im.convert("RGB"))
    assert pixels.shape == (900, 1600, 3) and pixels.std() > 20  # a drawn screen, not a blank one
    shutil.copy(gui_session["shot"], os.path.join(ROOT, "build", "tests-addon", "panel.png"))  # for docs/panel.png


@pytest.mark.slow
def test_generate_dataset_runs_from_the_gui(gui_session):
    """The modal operator: progress from the background process, then the finished dataset."""
    statuses = gui_session["seen"]["statuses"]
    assert "Rendering image 1 of 1" in statuses and statuses[-1] == "Done: 1 train + 0 val images", statuses
    check_dataset(gui_session["dataset"], size=(128, 96))
