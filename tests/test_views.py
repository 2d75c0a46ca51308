"""Several views per drop: the plan, one settled scene per drop, and a resume that settles a
drop again to render its missing views byte for byte."""

import json
import os
import shutil

import numpy as np
import pytest

from support import TINY, dataset_files, render_cli

from pipeline.core.config.config import SceneConfig
from pipeline.core.scene.plan import plan_images, shard_jobs
from pipeline.core.scene.sampling import image_seed, sample_view

VIEWS = TINY + ["--set", "camera.views_per_scene=2"]


def test_one_view_per_drop_plans_what_it_always_did():
    cfg = SceneConfig().replace(output={"num_train": 5, "num_val": 3})
    for j in plan_images(cfg):
        assert (j.seed, j.drop_seed, j.drop, j.view) == (image_seed(0, j.split, j.index),) * 2 + (j.image_id, 0)


def test_views_of_a_drop_share_its_scene_and_differ_in_camera_and_seed():
    cfg = SceneConfig().replace(camera={"views_per_scene": 3}, output={"num_train": 7, "num_val": 4},
                                objects={"count": [4, 4], "labels": False})
    jobs = plan_images(cfg)
    assert [(j.drop, j.view) for j in jobs] == [(1, 0), (1, 1), (1, 2), (2, 0), (2, 1), (2, 2), (3, 0),
                                                (4, 0), (4, 1), (4, 2), (5, 0)]  # no drop spans two splits
    assert len({j.seed for j in jobs}) == len(jobs)
    # A drop's first view is the image one view per drop would plan for that drop's index.
    single = {(j.split, j.index): j.seed for j in plan_images(cfg.replace(camera={"views_per_scene": 1}))}
    assert all(j.seed == single[(j.split, j.index // 3)] for j in jobs if j.view == 0)
    from pipeline.core.scene.assets import build_library

    lib = build_library(cfg.objects, 0, "train")
    a, b = (sample_view(cfg, lib, j) for j in jobs[:2])
    assert (a.bin, a.objects, a.lighting) == (b.bin, b.objects, b.lighting)
    assert a.camera != b.camera and (a.image_id, a.seed) != (b.image_id, b.seed)
    # Shards take whole drops.
    shards = [shard_jobs(jobs, k, 2) for k in (1, 2)]
    assert sorted(j.image_id for s in shards for j in s) == list(range(1, 12))
    assert all(len({j.drop for j in s} & {j.drop for j in t}) == 0 for s, t in [shards])


def _world_poses(record):
    im = record["image"]
    R_wc, c = np.array(im["cam_R_world_from_cam"]), np.array(im["cam_position"])
    return {a["id"] % 1000: (R_wc @ np.array(a["pose"]["R_cam"]), R_wc @ np.array(a["pose"]["t_cam"]) + c)
            for a in record["annotations"]}


@pytest.mark.blender
@pytest.mark.slow
def test_views_resume_per_image_to_the_same_bytes(tmp_path):
    """Five 64x48 images in drops of two views; then the same folder with the second view of
    drop 1 and all of drop 2 taken away: the rerun settles drops 1 and 2 again and renders
    exactly the missing images."""
    whole = tmp_path / "whole"
    proc = render_cli(whole, *VIEWS)
    assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-2000:]
    records = {}
    for split in ("train", "val"):
        for name in sorted(os.listdir(whole / "records" / split)):
            records[int(name[:6])] = json.loads((whole / "records" / split / name).read_text())
    assert [(r["image"]["drop"], r["image"]["view"]) for _, r in sorted(records.items())] == \
        [(1, 0), (1, 1), (2, 0), (3, 0), (3, 1)]
    one, two = _world_poses(records[1]), _world_poses(records[2])
    for k in one.keys() & two.keys():  # one settled scene, seen twice
        assert np.allclose(one[k][0], two[k][0], atol=1e-6) and np.allclose(one[k][1], two[k][1], atol=1e-6)
    assert records[1]["image"]["cam_position"] != records[2]["image"]["cam_position"]

    part = tmp_path / "part"
    shutil.copytree(whole, part)
    shutil.rmtree(part / "annotations")
    for image_id in (2, 3):
        for sub in ("records", "images", "depth"):
            ext = "json" if sub == "records" else "png"
            os.unlink(part / sub / "train" / f"{image_id:06d}.{ext}")
    rerun = render_cli(part, *VIEWS)
    assert rerun.returncode == 0, rerun.stdout[-2000:] + rerun.stderr[-2000:]
    assert "resuming: 3 of 5 images already done" in rerun.stdout
    assert "image 000002 (view 2 of drop 1)" in rerun.stdout and "image 000003 (view 1 of drop 2)" in rerun.stdout
    resumed, full = dataset_files(part), dataset_files(whole)
    assert sorted(resumed) == sorted(full)
    assert [rel for rel in full if resumed[rel] != full[rel]] == []
