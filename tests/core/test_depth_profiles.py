"""[depth_sensor] schema and the depth-sensor profiles: built-ins, user files, strict errors."""

import subprocess
import sys

import pytest

from support import ROOT

from pipeline.core.config.config import ConfigError, SceneConfig, config_from_dict, dump_toml, load_preset
from pipeline.core.config.depth_profiles import (BUILTIN_PROFILES, DEFAULT_PROFILE, load_profile, profile_for,
                                          profile_record)
from pipeline.core.sensors.depth_sensor import decode_sensor_depth, sensor_depth_png, sensor_record

import numpy as np
import tomllib


def test_builtin_profiles_cite_their_source_and_cover_the_three_kinds():
    assert {"azure_kinect_nfov_unbinned", "realsense_d435", "ensenso_n35"} <= set(BUILTIN_PROFILES)
    for name, p in BUILTIN_PROFILES.items():
        assert p.name == name and p.citation and p.min_depth_m < p.max_depth_m
    ak = BUILTIN_PROFILES["azure_kinect_nfov_unbinned"]
    # Microsoft's Azure Kinect DK hardware specification, NFOV unbinned.
    assert (ak.kind, ak.width_px, ak.height_px, ak.hfov_deg, ak.vfov_deg) == ("tof", 640, 576, 75.0, 65.0)
    assert (ak.min_depth_m, ak.max_depth_m) == (0.5, 3.86)
    assert BUILTIN_PROFILES["realsense_d435"].baseline_m == 0.05
    assert BUILTIN_PROFILES["ensenso_n35"].kind == "active_stereo"


def test_default_is_ideal_and_the_section_round_trips():
    cfg = SceneConfig()
    assert cfg.depth_sensor.kind == "ideal" and profile_for(cfg.depth_sensor) is None
    tof = config_from_dict({"depth_sensor": {"kind": "tof", "ambient_light": 0.25}})
    assert profile_for(tof.depth_sensor).name == DEFAULT_PROFILE["tof"]
    assert config_from_dict(tomllib.loads(dump_toml(tof))) == tof


def test_user_profile_is_read_relative_to_the_preset(tmp_path):
    (tmp_path / "sensors").mkdir()
    (tmp_path / "sensors" / "my_tof.toml").write_text(
        'kind = "tof"\nname = "cell_7_tof"\nwidth_px = 320\nheight_px = 240\nhfov_deg = 70.0\nvfov_deg = 55.0\n'
        'min_depth_m = 0.2\nmax_depth_m = 2.0\ntof_noise_floor_m = 0.001\ntof_noise_1m_m = 0.004\n'
        'tof_min_return = 0.05\ntof_saturation_return = 20.0\n')
    (tmp_path / "p.toml").write_text('[depth_sensor]\nkind = "tof"\nprofile = "sensors/my_tof.toml"\n')
    cfg = load_preset(str(tmp_path / "p.toml"))
    assert cfg.depth_sensor.profile == str(tmp_path / "sensors" / "my_tof.toml")
    p = profile_for(cfg.depth_sensor)
    assert (p.name, p.width_px, p.tof_noise_1m_m) == ("cell_7_tof", 320, 0.004)
    rec = sensor_record(cfg.depth_sensor)
    assert rec["profile"] == "cell_7_tof" and rec["profile_numbers"]["max_depth_m"] == 2.0
    assert profile_record(p)["kind"] == "tof"


@pytest.mark.parametrize("profile_text, expected", [
    ('kind = "tof"\ncolour = 3\n', "colour: unknown key"),
    ('kind = "tof"\nwidth_px = "wide"\n', "width_px: expected a number"),
    ('kind = "tof"\nmin_depth_m = 3.0\nmax_depth_m = 1.0\n', "min_depth_m 3.0 is not below"),
    ('kind = "sonar"\n', "kind: 'sonar' is not one of"),
    ('width_px = 320\n', "no kind"),
    ('kind = "active_stereo"\nbaseline_m = 0.05\nnum_disparities = 100\nblock_size = 5\n', "multiple of 16"),
    ('kind = "tof"\ntof_noise_floor_m = 0.01\ntof_noise_1m_m = 0.001\n', "includes the floor"),
    ("kind = ", "not valid TOML"),
])
def test_bad_user_profiles_name_the_key_and_the_file(tmp_path, profile_text, expected):
    (tmp_path / "bad.toml").write_text(profile_text)
    with pytest.raises(ConfigError) as exc:
        load_profile("bad.toml", str(tmp_path))
    assert expected in str(exc.value) and "bad.toml" in str(exc.value)


@pytest.mark.parametrize("section, expected", [
    ({"kind": "tof", "profile": "kinect_v9"}, "depth_sensor.profile: 'kinect_v9' is not a built-in profile"),
    ({"kind": "tof", "profile": "realsense_d435"}, "is a profile of kind 'active_stereo', but depth_sensor.kind is 'tof'"),
    ({"kind": "tof", "profile": "missing.toml"}, "profile file not found"),
    ({"kind": "ideal", "profile": "azure_kinect_nfov_unbinned"}, "depth_sensor.kind is 'ideal'"),
    ({"kind": "tof", "write_ir_pair": True}, "only an active_stereo sensor has an IR pair"),
    ({"kind": "lidar"}, "depth_sensor.kind: 'lidar' is not one of"),
])
def test_bad_sections_are_config_errors_naming_the_key(section, expected):
    with pytest.raises(ConfigError) as exc:
        config_from_dict({"depth_sensor": section}, source="p.toml")
    assert expected in str(exc.value) and str(exc.value).startswith("p.toml")


def test_active_stereo_is_refused_until_this_build_has_it(tmp_path):
    from pipeline.core.config.depth_profiles import AVAILABLE_KINDS
    if "active_stereo" in AVAILABLE_KINDS:
        pytest.skip("this build simulates active stereo")
    preset = tmp_path / "stereo.toml"
    preset.write_text('[depth_sensor]\nkind = "active_stereo"\n')
    run = subprocess.run([sys.executable, f"{ROOT}/pipeline/render.py", "--preset", str(preset), "--out",
                          str(tmp_path / "out")], capture_output=True, text=True, cwd=ROOT, timeout=120)
    assert run.returncode == 2, run.stderr
    assert "depth_sensor.kind: 'active_stereo' is not available in this build" in run.stderr
    assert not (tmp_path / "out").exists()


def test_sensor_depth_png_keeps_units_and_zero_invalid():
    d = np.array([[0.0, 0.5, np.inf], [1.23456, 7.0, np.nan]])
    v = sensor_depth_png(d, 0.1)
    assert v.dtype == np.uint16 and v.tolist() == [[0, 5000, 0], [12346, 0, 0]]  # 7 m > 6.5535 m: invalid
    assert np.allclose(decode_sensor_depth(v, 0.1), [[0, 0.5, 0], [1.2346, 0, 0]])


def test_a_resume_refuses_a_changed_user_profile_file(tmp_path):
    from pipeline.core.folder import dataset, lock

    prof = tmp_path / "cell.toml"
    prof.write_text('kind = "tof"\ntof_noise_floor_m = 0.001\ntof_noise_1m_m = 0.002\n')
    cfg = SceneConfig().replace(depth_sensor={"kind": "tof", "profile": str(prof)})
    out = tmp_path / "out"
    with lock.hold_folder(str(out)):
        dataset.prepare_output(cfg, str(out))
    with lock.hold_folder(str(out)):
        dataset.prepare_output(cfg, str(out))  # unchanged: reopens
    prof.write_text('kind = "tof"\ntof_noise_floor_m = 0.001\ntof_noise_1m_m = 0.009\n')
    with pytest.raises(ConfigError) as exc:
        with lock.hold_folder(str(out)):
            dataset.prepare_output(cfg, str(out))
    assert "depth_sensor.profile file's content changed" in str(exc.value)
