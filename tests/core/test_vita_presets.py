"""The ViTA-SimData presets keep what the paper says (REFERENCE.md section 1): 15-20 objects
dropped into a bin, a top-view camera, 383 train + 200 val images, disjoint object models
between the splits, and, for presets/vita_simdata.toml, "everyday items such as cans and
bottles" (a mix of at least four families). Pure: no render, no physics."""

import os

import pytest

from pipeline.core.config.config import IntRange, load_preset
from pipeline.core.scene.assets import build_library
from pipeline.core.scene.user_meshes import geometry_signature, same_geometry

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
PRESETS = ("vita_simdata.toml", "vita_simdata_slim.toml")


def _load(name):
    return load_preset(os.path.join(ROOT, "presets", name))


@pytest.mark.parametrize("name", PRESETS)
def test_keeps_the_papers_set_up(name):
    cfg = _load(name)
    assert (cfg.output.num_train, cfg.output.num_val) == (383, 200)
    assert cfg.objects.count == IntRange(15, 20)
    assert cfg.camera.tilt_jitter_deg <= 5  # top view
    assert not cfg.objects.mesh_dir  # procedural families only: nothing outside the repository


def test_vita_simdata_drops_cans_and_bottles_among_four_families():
    families = _load("vita_simdata.toml").objects.families
    assert len(families) >= 4
    assert {"can", "bottle"} <= set(families)


def test_the_slim_preset_is_slim_boxes_only():
    assert _load("vita_simdata_slim.toml").objects.families == ("slim_box",)


@pytest.mark.parametrize("name", PRESETS)
def test_train_and_val_models_are_disjoint(name):
    cfg = _load(name)
    train, val = (build_library(cfg.objects, cfg.output.seed, s) for s in ("train", "val"))
    assert len(train) == len(val) == len(cfg.objects.families) * cfg.objects.models_per_family
    assert {a.family for a in train} == {a.family for a in val} == set(cfg.objects.families)
    assert not {a.name for a in train} & {a.name for a in val}
    sig_train = [geometry_signature(a.mesh.vertices, a.mesh.faces) for a in train]
    for b in val:  # by shape, not only by name: no val model is a train model moved or scaled
        sig = geometry_signature(b.mesh.vertices, b.mesh.faces)
        assert not any(same_geometry(sig, s) for s in sig_train), b.name
