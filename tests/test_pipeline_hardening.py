"""The renderer's and checker's small slips (issue 25, item 7): each fixed, each with its case.

A texture that does not decode is treated as a missing one, an empty preset is refused
unless it says it means the defaults, the checker on a read-only dataset reports the data's
verdict and then the pictures it could not write, and an empty path names its flag.
"""

import os
import shutil
import subprocess
import sys
import warnings

import numpy as np
import pytest
import trimesh
from PIL import Image

from support import ROOT, one_error_line

from pipeline.core.config.config import DEFAULTS_MARKER, ConfigError, SceneConfig, load_preset
from pipeline.core.scene.user_meshes import MeshLookWarning, load_user_meshes

QUICK = os.path.join(ROOT, "presets", "quick.toml")


def _textured_box(folder):
    """An OBJ with texture coordinates, its .mtl and a 16x16 PNG texture (material_0.png)."""
    folder.mkdir()
    box = trimesh.creation.box((0.08, 0.05, 0.03))
    rng = np.random.default_rng(0)
    texture = Image.fromarray((rng.random((16, 16, 3)) * 255).astype(np.uint8))
    box.visual = trimesh.visual.TextureVisuals(uv=rng.random((len(box.vertices), 2)), image=texture)
    box.export(folder / "box.obj")
    (png,) = folder.glob("*.png")
    return png


@pytest.mark.parametrize("damage, reason", [
    (lambda png: png.write_bytes(os.urandom(3000)), "not an image format Pillow reads"),
    (lambda png: png.write_bytes(png.read_bytes()[:60]), "OSError"),
])
def test_a_texture_that_does_not_decode_is_warned_about_and_replaced_like_a_missing_one(tmp_path, damage, reason):
    png = _textured_box(tmp_path / "good")
    (good,) = load_user_meshes(str(tmp_path / "good"))
    assert good.look is not None and good.look.base_color_texture is not None
    shutil.copytree(tmp_path / "good", tmp_path / "bad")
    damage(tmp_path / "bad" / png.name)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        (bad,) = load_user_meshes(str(tmp_path / "bad"))
    looks = [str(w.message) for w in caught if issubclass(w.category, MeshLookWarning)]
    assert len(looks) == 1, looks
    assert looks[0].startswith(f"{tmp_path / 'bad' / 'box.obj'}: uses the texture {png.name} (in material.mtl), "
                               f"which does not decode as an image (")
    assert reason in looks[0] and looks[0].endswith("; it gets a random look")
    assert bad.look is None, "an undecodable texture must not leave an untextured own look behind"


@pytest.mark.parametrize("text", ["", "\n\n", "# my preset\n# (nothing here yet)\n", "[render]\n[camera]\n"])
def test_a_preset_that_sets_nothing_is_refused_naming_the_file(tmp_path, capsys, text):
    from pipeline.cli import main

    preset = tmp_path / "empty.toml"
    preset.write_text(text)
    out = tmp_path / "out"
    rc = main(["--preset", str(preset), "--out", str(out)])  # refused before anything imports Blender
    captured = capsys.readouterr()
    assert rc == 2
    line = one_error_line(captured.err, captured.out)
    assert line == (f"error: {preset}: the preset sets no value (it is empty or only comments); to render the "
                    f"built-in defaults, give it a line '{DEFAULTS_MARKER}' or use presets/default.toml")
    assert not out.exists()


def test_a_preset_that_says_it_means_the_defaults_loads_them(tmp_path):
    preset = tmp_path / "defaults.toml"
    preset.write_text(f"{DEFAULTS_MARKER}\n# every value as the field table gives it\n")
    assert load_preset(str(preset)) == SceneConfig()
    preset.write_text("# amodal: default\n")  # a near miss is not the marker
    with pytest.raises(ConfigError, match="the preset sets no value"):
        load_preset(str(preset))


@pytest.mark.parametrize("args, expected", [
    (["--preset", QUICK, "--out", ""], "error: --out: empty path"),
    (["--preset", "", "--out", "somewhere"], "error: --preset: empty path"),
])
def test_an_empty_path_names_its_flag(tmp_path, capsys, args, expected):
    from pipeline.cli import main

    rc = main(args)
    captured = capsys.readouterr()
    assert rc == 2 and one_error_line(captured.err, captured.out) == expected


def test_merge_into_an_empty_path_says_so(tmp_path):
    from pipeline.core.folder.dataset import prepare_output
    from pipeline.core.folder.lock import hold_folder

    shard = tmp_path / "shard"
    with hold_folder(str(shard)):  # a shard folder whose run has not finished an image yet
        prepare_output(SceneConfig(), str(shard))
    proc = subprocess.run([sys.executable, "-m", "pipeline.merge", "", str(shard)], capture_output=True,
                          text=True, cwd=ROOT, timeout=120)
    assert proc.returncode == 2
    assert one_error_line(proc.stderr, proc.stdout) == "error: the output folder is an empty path"


@pytest.fixture
def read_only_dataset(quick_dataset, tmp_path):
    """A copy of the quick dataset on which nothing can be written, as on a read-only share.

    As root, permission bits do not stop writes, so the copy is bind-mounted read-only.
    """
    src = tmp_path / "dataset"
    shutil.copytree(quick_dataset, src, ignore=shutil.ignore_patterns("check"))
    if os.geteuid() != 0:
        for dirpath, _, files in os.walk(src):
            for name in files:
                os.chmod(os.path.join(dirpath, name), 0o444)
            os.chmod(dirpath, 0o555)
        yield src
        for dirpath, _, _ in os.walk(src):
            os.chmod(dirpath, 0o755)
        return
    ro = tmp_path / "read-only"
    ro.mkdir()
    for cmd in (["mount", "--bind", str(src), str(ro)], ["mount", "-o", "remount,ro,bind", str(ro)]):
        proc = subprocess.run(cmd, capture_output=True, text=True)
        if proc.returncode != 0:
            subprocess.run(["umount", str(ro)], capture_output=True)
            pytest.skip(f"cannot make a read-only mount here: {proc.stderr.strip()}")
    try:
        yield ro
    finally:
        subprocess.run(["umount", str(ro)], check=True)


def test_the_checker_on_a_read_only_dataset_gives_the_verdict_then_the_pictures_error(read_only_dataset):
    proc = subprocess.run([sys.executable, "-m", "pipeline.check", str(read_only_dataset)], capture_output=True,
                          text=True, cwd=ROOT, timeout=300)
    assert proc.returncode == 2, proc.stdout[-2000:] + proc.stderr[-2000:]
    line = one_error_line(proc.stderr, proc.stdout)
    assert line.startswith(f"error: cannot write the pictures to {read_only_dataset / 'check'} (")
    assert "pass --pictures OUTDIR to write them elsewhere, or --no-pictures" in line
    assert "\nno violations\n" not in proc.stdout + "\n"
    assert proc.stdout.rstrip().endswith("no violations in the data, but the pictures were not written (see the "
                                         "error)")
    assert not (read_only_dataset / "check").exists()


@pytest.mark.blender
def test_a_drop_that_hits_the_frame_limit_says_so_in_the_progress_line_and_the_record(tmp_path):
    """As the add-on says "frame limit reached", so does a batch run, and the record keeps it."""
    import json

    from support import render_cli

    out = tmp_path / "limit"
    proc = render_cli(out, "--num", "1", "--set", "camera.width_px=64", "--set", "camera.height_px=48",
                      "--set", "lighting.hdris=[]", "--set", "objects.count=[3,3]", "--set", "physics.max_frames=2")
    assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-2000:]
    (line,) = [x for x in proc.stdout.splitlines() if x.startswith("[1/1] ")]
    assert "physics frames (frame limit reached before they settled);" in line, line
    assert json.loads((out / "records" / "train" / "000001.json").read_text())["image"]["settled"] is False
