import numpy as np
import pytest

from pipeline.core.config.config import FAMILIES, MATERIAL_KINDS, ObjectsConfig
from pipeline.core.scene.assets import build_library
from pipeline.core.scene.materials import (MATERIAL_SPEC_KINDS, Band, MaterialSpec, sample_bin_material,
                                     sample_material, srgb_to_linear)

LIB = {a.family: a for a in build_library(ObjectsConfig(families=FAMILIES, models_per_family=1), 0, "train")}


def _valid(spec):
    assert spec.kind in MATERIAL_SPEC_KINDS
    for color in [spec.base_color] + [b.color for b in spec.bands]:
        assert len(color) == 3 and all(0.0 <= c <= 1.0 for c in color)
    for v in (spec.metallic, spec.roughness, spec.transmission):
        assert 0.0 <= v <= 1.0
    assert spec.ior >= 1.0 and spec.pattern_scale >= 0.0


@pytest.mark.parametrize("labels", [False, True], ids=["bands", "labels"])
@pytest.mark.parametrize("family", FAMILIES)
def test_every_family_gets_a_fitting_valid_look(family, labels):
    asset = LIB[family]
    z0, z1 = asset.mesh.bounds[:, 2]
    specs = [sample_material(asset, np.random.default_rng(s), labels=labels) for s in range(40)]
    for spec in specs:
        _valid(spec)
        for band in spec.bands:
            assert z0 - 1e-9 <= band.z_lo < band.z_hi <= z1 + 1e-9
    kinds = {s.kind for s in specs}
    printed = family not in ("mug", "cup")
    assert all((s.label is not None) == (labels and printed) for s in specs)
    # A printed label replaces a can's label band, a bottle's and a jar's label band (cap and lid stay).
    label_bands = {"can": 1, "canister": 1, "bottle": 1, "tall_bottle": 1, "jar": 1}.get(family, 0) if labels else 0
    if family in ("can", "canister"):
        assert kinds == {"metal"} and all(s.metallic == 1.0 and len(s.bands) == 1 - label_bands for s in specs)
    if family in ("bottle", "tall_bottle"):
        assert "glass" in kinds and all(len(s.bands) == 2 - label_bands for s in specs)
        assert any(s.transmission > 0.8 for s in specs)
    if family in ("box", "carton"):
        assert kinds == {"cardboard"}
    if family == "jar":
        assert all(s.kind == "glass" and s.bands[-1].metallic >= 0.5 and len(s.bands) == 2 - label_bands
                   for s in specs)
    if family in ("mug", "cup", "tube", "pouch"):
        assert kinds == {"plastic"} and all(s.transmission == 0.0 for s in specs)


def test_cap_band_sits_on_the_cap():
    asset = LIB["bottle"]
    cap = asset.mesh.metadata["regions"]["cap"]
    spec = sample_material(asset, np.random.default_rng(0))
    assert (spec.bands[-1].z_lo, spec.bands[-1].z_hi) == cap
    assert cap[1] == pytest.approx(asset.mesh.bounds[1, 2])


def test_instances_differ_and_seeds_repeat():
    asset = LIB["mug"]
    colors = {sample_material(asset, np.random.default_rng(s)).base_color for s in range(20)}
    assert len(colors) == 20
    assert sample_material(asset, np.random.default_rng(5)) == sample_material(asset, np.random.default_rng(5))


def test_jars_and_pet_bottles_are_full_of_their_models_content_without_taking_instance_draws():
    import dataclasses

    lib = build_library(ObjectsConfig(families=("jar", "bottle"), models_per_family=40), 0, "train")
    jars = [a for a in lib if a.family == "jar"]
    filled = []
    for asset in jars:
        specs = [sample_material(asset, np.random.default_rng(s)) for s in range(6)]
        # One content per model: every instance is full of the same food (the lid may differ;
        # a clear brine keeps each jar's own glass tint).
        spec = specs[0]
        assert len({(s.transmission, s.filled) for s in specs}) == 1
        assert not spec.filled or len({s.base_color for s in specs}) == 1
        assert spec.filled == (spec.transmission == 0.0)
        filled.append(spec.filled)
        # The content comes from the model's seed: the instance's stream is drawn as far as
        # for an empty jar, so its density and every later draw are unchanged.
        a, b = np.random.default_rng(7), np.random.default_rng(7)
        sample_material(asset, a)
        empty = sample_material(dataclasses.replace(asset, print_seed=None), b, labels=False)
        assert a.random() == b.random() and empty.transmission == 1.0 and not empty.filled
    assert 0.6 < np.mean(filled) < 0.95  # mostly an opaque food, some honey, oil or brine
    pet = [sample_material(a, np.random.default_rng(k)) for k, a in enumerate(lib) if a.family == "bottle"]
    assert any(s.filled and s.kind == "plastic" for s in pet) and any(s.transmission > 0.8 for s in pet)


def test_user_meshes_are_plastic_metal_or_rubber():
    user = build_library(ObjectsConfig(models_per_family=1), 0, "train")[0]
    user = type(user)(name="user_x", family="user", split="train", mesh=user.mesh, concave=False)
    kinds = {sample_material(user, np.random.default_rng(s)).kind for s in range(60)}
    assert kinds == {"plastic", "metal", "rubber"}


@pytest.mark.parametrize("kind", MATERIAL_KINDS)
def test_bin_materials(kind):
    specs = [sample_bin_material(kind, np.random.default_rng(s)) for s in range(20)]
    for spec in specs:
        _valid(spec)
        assert spec.kind == kind and spec.transmission == 0.0
    assert len({s.base_color for s in specs}) > 1
    if kind == "metal":
        assert all(s.metallic == 1.0 for s in specs)


def test_unknown_bin_kind_is_an_error():
    with pytest.raises(ValueError, match="marble"):
        sample_bin_material("marble", np.random.default_rng(0))


def test_spec_validates_its_fields():
    with pytest.raises(ValueError):
        MaterialSpec("stone", (0.5, 0.5, 0.5))
    with pytest.raises(ValueError):
        MaterialSpec("metal", (0.5, 0.5, 0.5), roughness=1.5)
    with pytest.raises(ValueError):
        MaterialSpec("metal", (0.5, 0.5, 0.5), bands=(Band(0.02, 0.01, (1.0, 0.0, 0.0)),))


def test_srgb_to_linear_known_values():
    assert srgb_to_linear((0.0, 1.0, 0.5)) == pytest.approx((0.0, 1.0, 0.21404), abs=1e-5)
