"""Preset loading: strict, typed, and lossless when written back."""

import glob
import os
import tomllib

import pytest

from pipeline.core.config.config import (ConfigError, IntRange, Range, SceneConfig, config_from_dict,
                                  config_to_dict, dump_toml, load_preset)

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
PRESETS = sorted(glob.glob(os.path.join(ROOT, "presets", "*.toml")))


def write(tmp_path, text, name="p.toml"):
    path = tmp_path / name
    path.write_text(text)
    return str(path)


@pytest.mark.parametrize("path", PRESETS, ids=os.path.basename)
def test_every_shipped_preset_loads_and_round_trips(path):
    cfg = load_preset(path)
    assert config_from_dict(tomllib.loads(dump_toml(cfg))) == cfg


def test_default_preset_documents_every_field_with_its_default():
    with open(os.path.join(ROOT, "presets", "default.toml"), "rb") as fh:
        data = tomllib.load(fh)
    assert data == config_to_dict(SceneConfig())
    text = open(os.path.join(ROOT, "presets", "default.toml")).read()
    assert all("#" in line for line in text.splitlines() if "=" in line)


def test_missing_keys_keep_defaults_and_ranges_accept_scalars(tmp_path):
    cfg = load_preset(write(tmp_path, "[objects]\ncount = 7\n[camera]\nheight_m = [0.5, 0.6]\n"))
    assert cfg.objects.count == IntRange(7, 7)
    assert cfg.camera.height_m == Range(0.5, 0.6)
    assert cfg.render == SceneConfig().render


@pytest.mark.parametrize("text, expected", [
    ("[objects]\ncolour = 3\n", "objects.colour: unknown key"),
    ("[objets]\ncount = 3\n", "unknown section [objets]"),
    ("[render]\nsamples = 'many'\n", "render.samples: expected a number"),
    ("[render]\nsamples = 2.5\n", "render.samples: expected an integer"),
    ("[render]\ndenoise = 1\n", "render.denoise: expected true or false"),
    ("[objects]\ncount = [21, 20]\n", "objects.count: min 21 > max 20"),
    ("[objects]\ncount = [0, 3]\n", "objects.count: 0 is below the minimum 1"),
    ("[camera]\nwidth_px = 1\n", "camera.width_px: 1 is below the minimum 8"),
    ("[render]\namodal_method = 'fast'\n", "render.amodal_method: 'fast' is not one of"),
    ("[objects]\nfamilies = ['can', 'spoon']\n", "objects.families: 'spoon' is not one of"),
    ("[objects]\nmesh_dir = 'no/such/folder'\n", "objects.mesh_dir: folder"),
    ("[objects]\nfamilies = []\n", "families is empty and no objects.mesh_dir"),
    ("[output]\nnum_train = 0\nnum_val = 0\n", "nothing to render"),
    ("[render]\nlook = 'punchy'\n", "render.look: punchy is a look of the agx view transform only, not of standard"),
    ("[render]\nlook = 'punchy'\nview_transform = 'filmic'\n", "render.look: punchy is a look of the agx view transform only, not of filmic"),
    ("[render]\nlook = 'punchy'\nview_transform = 'khronos_pbr_neutral'\n", "render.look: punchy is a look of the agx view transform only, not of khronos_pbr_neutral"),
    ("[render\nsamples = 3\n", "not valid TOML"),
    ("[objects]\nfamilies = ['can', 'box']\nfamily_weights = [1, 2, 3]\n",
     "objects.family_weights: 3 weights for 2 families; give 2"),
    ("[objects]\nfamilies = ['can', 'box']\nfamily_weights = [1, 0]\n", "objects.family_weights: every weight must be above 0"),
    ("[objects]\nfamily_weights = 2\n", "objects.family_weights: expected a list of weights"),
    ("[objects]\nfamily_weights = [1, 'x', 1, 1, 1, 1, 1, 1]\n", "objects.family_weights: expected a number"),
])
def test_bad_presets_name_the_file_and_the_problem(tmp_path, text, expected):
    path = write(tmp_path, text)
    with pytest.raises(ConfigError) as err:
        load_preset(path)
    assert path in str(err.value)
    assert expected in str(err.value)


def test_missing_preset_file_is_a_config_error(tmp_path):
    with pytest.raises(ConfigError, match="preset file not found"):
        load_preset(str(tmp_path / "nope.toml"))


def test_mesh_dir_resolves_relative_to_the_preset(tmp_path):
    (tmp_path / "meshes").mkdir()
    cfg = load_preset(write(tmp_path, "[objects]\nmesh_dir = 'meshes'\n"))
    assert cfg.objects.mesh_dir == str(tmp_path / "meshes")


def test_replace_validates_overrides():
    cfg = SceneConfig().replace(render={"samples": 3})
    assert cfg.render.samples == 3
    with pytest.raises(ConfigError, match="samples"):
        SceneConfig().replace(render={"samples": -1})
