"""Nothing silently wrong: bad input exits 2 in one line, resumes compare contents, one run per folder.

Each test is a case a hostile but realistic user ran (issue 10). Most fail validation before
anything renders, so they run in seconds; the dataset cases reuse the session's renders.
"""

import json
import os
import shutil
import signal
import subprocess
import sys
import time

import numpy as np
import pytest
import trimesh

import support
from support import ROOT, TINY, render_cli

from pipeline.core.checks import checks
from pipeline.core.config.config import ConfigError, SceneConfig, config_to_dict, load_preset
from pipeline.core.config.strict_toml import dump_tables, read_toml, toml_value
from pipeline.core.folder import dataset, fingerprint, lock

QUICK = os.path.join(ROOT, "presets", "quick.toml")


def one_error_line(proc):
    """The process failed with exactly one ``error:`` line and no traceback; returns that line."""
    return support.one_error_line(proc.stderr, proc.stdout)


def meshes(folder, *names):
    folder.mkdir(exist_ok=True)
    for name in names:
        shape = {"box": trimesh.creation.box((0.08, 0.05, 0.03)),
                 "rod": trimesh.creation.cylinder(radius=0.03, height=0.1, sections=16),
                 "ball": trimesh.creation.icosphere(subdivisions=1, radius=0.04)}[name.split(".")[0]]
        shape.export(folder / name)
    return folder


# ---------------------------------------------------------------- config machinery

@pytest.mark.parametrize("text", ["a\nb", 'q"uote', "back\\slash", "tab\there", "bell\x07", "ünïcode"])
def test_toml_strings_round_trip_with_control_characters(tmp_path, text):
    path = tmp_path / "t.toml"
    path.write_text(dump_tables({"objects": {"mesh_dir": text}}))
    assert read_toml(path) == {"objects": {"mesh_dir": text}}
    assert "\n" not in toml_value(text)


def test_a_mesh_dir_with_a_newline_writes_a_config_that_reads_back(tmp_path):
    mesh_dir = meshes(tmp_path / "two\nlines", "box.obj", "rod.obj")
    cfg = SceneConfig().replace(objects={"mesh_dir": str(mesh_dir), "families": []})
    out = tmp_path / "out"
    with lock.hold_folder(str(out)):
        dataset.prepare_output(cfg, str(out))
    again, _ = dataset.read_dataset_config(str(out))
    assert again == cfg and again.objects.mesh_dir == str(mesh_dir)
    with lock.hold_folder(str(out)):
        dataset.prepare_output(cfg, str(out))  # the resume reads it back and accepts it


@pytest.mark.parametrize("data, expected", [
    (b"[render]\nsamples = 4 # \xff\xfe\n", "not UTF-8 text"),
    (b"samples = 4\n", "unknown top-level key 'samples'; every setting belongs in a section"),
    (b"[render]\nsamples = nan\n", "render.samples: expected a finite number"),
    (b"[render]\nsamples = 1e400\n", "render.samples: expected a finite number"),
])
def test_bad_presets_name_the_file_and_key(tmp_path, data, expected):
    path = tmp_path / "p.toml"
    path.write_bytes(data)
    with pytest.raises(ConfigError) as err:
        load_preset(str(path))
    assert expected in str(err.value) and str(path) in str(err.value)


def test_the_trainer_uses_the_same_machinery_and_error_style(tmp_path):
    from train.config import ConfigError as TrainConfigError
    from train.config import load_config

    assert TrainConfigError is ConfigError
    path = tmp_path / "c.toml"
    path.write_bytes(b"[optim]\nlr = 1e-4 # \xff\n")
    for cfg_path, sets, expected in [(path, [], "not UTF-8 text"),
                                     (None, ["optim.lr=nan"], "--set optim.lr: expected a finite number"),
                                     (None, ["optim.nope=1"], "--set optim.nope: unknown key"),
                                     (None, ["oops"], "expected SECTION.KEY=VALUE")]:
        with pytest.raises(ConfigError, match=expected):
            load_config(cfg_path, sets)


# ---------------------------------------------------------------- the renderer's command line

@pytest.mark.parametrize("args, expected", [
    (["--num", str(10**9)], "--num 1000000000 gives output.num_train: 666666667 is above the maximum"),
    (["--set", "render.samples=nan"], "--set render.samples: expected a finite number"),
    (["--set", "nosuch.key=1"], "--set nosuch.key: unknown section [nosuch]"),
    (["--shard", "5/10"], "--shard 5/10: holds no images (3 images in 10 shards"),
])
def test_bad_flags_exit_2_in_one_line_and_write_nothing(tmp_path, capsys, args, expected):
    from pipeline.cli import main

    out = tmp_path / "out"
    rc = main(["--preset", QUICK, "--out", str(out), *args])  # in-process: nothing is imported from Blender
    err = capsys.readouterr().err
    assert rc == 2
    assert expected in one_error_line(subprocess.CompletedProcess([], rc, "", err))
    assert not out.exists()


@pytest.mark.parametrize("args, expected", [
    (["--python-version", "3"], "--python-version: expected X.Y"),
    (["--blender", "/no/such/blender"], "--blender /no/such/blender: No such file"),
])
def test_deps_bad_input_exits_2_in_one_line(args, expected):
    proc = subprocess.run([sys.executable, "-m", "pipeline.deps", *args], capture_output=True, text=True,
                          cwd=ROOT, timeout=120)
    assert proc.returncode == 2 and expected in one_error_line(proc)


def test_a_non_utf8_preset_exits_2(tmp_path):
    preset = tmp_path / "latin1.toml"
    preset.write_bytes("[render]\nsamples = 4  # r\xe9sum\xe9\n".encode("latin-1"))
    proc = render_cli(tmp_path / "out", preset=str(preset))
    assert proc.returncode == 2 and "not UTF-8 text" in one_error_line(proc) and str(preset) in proc.stderr


@pytest.mark.blender
def test_out_under_a_file_exits_2(tmp_path):
    (tmp_path / "file").write_text("x")
    proc = render_cli(tmp_path / "file" / "out", "--num", "1")
    assert proc.returncode == 2 and "cannot create the output folder" in one_error_line(proc)


@pytest.mark.blender
@pytest.mark.parametrize("files, expected", [
    ({"junk.obj": "not a mesh\n"}, "none of its 1 mesh files is usable"),
    ({"box.obj": None}, "no object models for the val split"),
])
def test_mesh_dirs_that_cannot_fill_both_splits_exit_2_before_anything_is_written(tmp_path, files, expected):
    folder = tmp_path / "meshes"
    folder.mkdir()
    for name, text in files.items():
        if text is None:
            meshes(folder, name)
        else:
            (folder / name).write_text(text)
    preset = tmp_path / "user.toml"
    preset.write_text("[objects]\nfamilies = []\nmesh_dir = 'meshes'\ncount = [2, 3]\n"
                      "[camera]\nwidth_px = 64\nheight_px = 48\n[output]\nnum_train = 1\nnum_val = 1\n")
    out = tmp_path / "out"
    proc = render_cli(out, preset=str(preset))
    assert proc.returncode == 2
    line = one_error_line(proc)
    assert expected in line or expected in proc.stderr, proc.stderr
    assert not out.exists(), "a refused run left files behind"


# ---------------------------------------------------------------- content fingerprint

def _prepared(tmp_path, mesh_dir, renderer=None):
    cfg = SceneConfig().replace(objects={"mesh_dir": str(mesh_dir), "families": []})
    out = tmp_path / "out"
    with lock.hold_folder(str(out)):
        dataset.prepare_output(cfg, str(out), renderer)
    return cfg, out


def test_a_resume_refuses_changed_added_or_removed_mesh_files_naming_them(tmp_path):
    mesh_dir = meshes(tmp_path / "m", "box.obj", "rod.obj")
    (mesh_dir / "box.mtl").write_text("newmtl a\nKd 1 0 0\n")
    cfg, out = _prepared(tmp_path, mesh_dir)
    fp = json.loads((out / fingerprint.FINGERPRINT_NAME).read_text())
    assert sorted(fp["meshes"]) == ["box.mtl", "box.obj", "rod.obj"]
    before = fingerprint.mesh_fingerprint(str(mesh_dir))

    trimesh.creation.icosphere(radius=0.04).export(mesh_dir / "box.obj")  # a sphere under the box's name
    meshes(mesh_dir, "ball.ply")
    (mesh_dir / "box.mtl").write_text("newmtl a\nKd 0 1 0\n")  # a texture or material counts too
    os.remove(mesh_dir / "rod.obj")
    with pytest.raises(ConfigError) as err:
        with lock.hold_folder(str(out)):
            dataset.prepare_output(cfg, str(out))
    msg = str(err.value)
    assert "made from other inputs" in msg and str(out) in msg
    assert "changed since: box.mtl, box.obj" in msg and "added since: ball.ply" in msg and "removed since: rod.obj" in msg
    assert json.loads((out / fingerprint.FINGERPRINT_NAME).read_text())["meshes"] == before, "refused but rewritten"


def test_a_moved_mesh_folder_with_the_same_bytes_resumes(tmp_path):
    mesh_dir = meshes(tmp_path / "m", "box.obj", "rod.obj")
    cfg, out = _prepared(tmp_path, mesh_dir)
    shutil.copytree(mesh_dir, tmp_path / "elsewhere")
    moved = cfg.replace(objects={"mesh_dir": str(tmp_path / "elsewhere")})
    with lock.hold_folder(str(out)):
        dataset.prepare_output(moved, str(out))


def test_a_resume_refuses_another_blender_naming_it(tmp_path):
    mesh_dir = meshes(tmp_path / "m", "box.obj", "rod.obj")
    here = {"blender": "5.0.1", "build_hash": "a3db93c5b259", "openimagedenoise": True}
    cfg, out = _prepared(tmp_path, mesh_dir, here)
    with pytest.raises(ConfigError, match=r"renderer blender '5.0.1' there, '4.3.2' here, openimagedenoise True there, False here"):
        with lock.hold_folder(str(out)):
            dataset.prepare_output(cfg, str(out), dict(here, blender="4.3.2", openimagedenoise=False))


@pytest.mark.blender
def test_the_renderer_refuses_a_resume_whose_mesh_changed(tmp_path):
    """The issue's case through the command line: box.obj replaced by a sphere, two meshes added."""
    mesh_dir = meshes(tmp_path / "meshes", "box.obj", "rod.obj", "ball.ply")
    preset = tmp_path / "user.toml"
    preset.write_text("[objects]\nfamilies = []\nmesh_dir = 'meshes'\nval_fraction = 0.4\n"
                      "[camera]\nwidth_px = 64\nheight_px = 48\n[output]\nnum_train = 2\nnum_val = 1\n")
    cfg = load_preset(str(preset))
    out = tmp_path / "out"
    with lock.hold_folder(str(out)):  # what the killed first run left: its folder and fingerprint
        dataset.prepare_output(cfg, str(out))
    trimesh.creation.icosphere(radius=0.04).export(mesh_dir / "box.obj")
    for name in ("new1.obj", "new2.obj"):
        shutil.copy(mesh_dir / "rod.obj", mesh_dir / name)
    proc = render_cli(out, preset=str(preset))
    assert proc.returncode == 2
    line = one_error_line(proc)
    assert "made from other inputs" in line and "box.obj" in line
    assert not (out / "records").exists()
    assert "Amodal Studio:" not in proc.stdout, "the refused run announced the run it refuses"


@pytest.mark.blender
def test_a_damaged_config_toml_is_named_not_a_traceback(tmp_path):
    out = tmp_path / "out"
    with lock.hold_folder(str(out)):
        dataset.prepare_output(SceneConfig(), str(out))
    (out / "config.toml").write_text('created = "x"\n[render\nsamples = 3\n')
    with pytest.raises(ConfigError, match=r"config.toml: not valid TOML"):
        dataset.prepare_output(SceneConfig(), str(out))
    proc = render_cli(out, "--num", "1")
    assert proc.returncode == 2 and "config.toml: not valid TOML" in one_error_line(proc)
    merged = subprocess.run([sys.executable, "-m", "pipeline.merge", str(tmp_path / "m"), str(out)],
                            capture_output=True, text=True, cwd=ROOT, timeout=120)
    assert merged.returncode == 2 and "config.toml: not valid TOML" in one_error_line(merged)


# ---------------------------------------------------------------- one process per folder

# Holds the lock until the test kills it: no time limit that a slow machine could outlast.
HOLD = ("import signal, sys; from pipeline.core.folder.lock import hold_folder\n"
        "with hold_folder(sys.argv[1]):\n    print('held', flush=True); signal.pause()\n")


@pytest.mark.blender
def test_a_second_run_is_refused_naming_the_holder_and_the_lock_dies_with_it(tmp_path):
    out = tmp_path / "out"
    holder = subprocess.Popen([sys.executable, "-c", HOLD, str(out)], cwd=ROOT, stdout=subprocess.PIPE, text=True)
    try:
        assert holder.stdout.readline().strip() == "held"
        with pytest.raises(lock.FolderBusy) as err:
            with lock.hold_folder(str(out)):
                pass
        msg = str(err.value)
        assert f"pid {holder.pid} on {os.uname().nodename}" in msg and "started 20" in msg
        proc = render_cli(out, "--num", "1")
        assert proc.returncode == 2 and f"in use by another run (pid {holder.pid}" in one_error_line(proc)
    finally:
        holder.send_signal(signal.SIGKILL)
        holder.wait(timeout=60)
    deadline = time.monotonic() + 60
    while True:  # the kernel drops a dead process's flock; wait for it without a fixed sleep
        try:
            with lock.hold_folder(str(out)):
                break
        except lock.FolderBusy:
            assert time.monotonic() < deadline, "the lock outlived its process"
            time.sleep(0.1)


def test_an_output_folder_that_cannot_be_created_is_bad_input():
    target = "/sys/amodal-studio-test/out"  # a file system that refuses new folders, as a read-only one does
    if os.access("/sys", os.W_OK) and not os.path.ismount("/sys"):
        pytest.skip("/sys accepts new folders here")
    with pytest.raises(ConfigError, match=r"/sys/amodal-studio-test/out: cannot create the output folder"):
        with lock.hold_folder(target):
            pass


def test_the_lock_is_reentrant_and_a_refused_new_folder_is_removed(tmp_path):
    out = tmp_path / "new"
    with lock.hold_folder(str(out)):
        with lock.hold_folder(str(out)):  # merge inside the farm's driver, say
            assert (out / lock.LOCK_NAME).exists()
    assert not out.exists(), "a folder created only to hold the lock stays behind"


# ---------------------------------------------------------------- the checker catches damage

@pytest.fixture
def copy(quick_dataset, tmp_path):
    dst = tmp_path / "dataset"
    shutil.copytree(quick_dataset, dst, ignore=shutil.ignore_patterns("check"))
    return dst


def _edit_text(path, old, new):
    text = path.read_text()
    assert old in text
    path.write_text(text.replace(old, new, 1))


def _first_record(root, split="train"):
    return sorted((root / "records" / split).glob("*.json"))[0]


CORRUPTIONS = {
    "rgb_random_bytes": (lambda r: (r / "images/train/000001.png").write_bytes(os.urandom(3000)),
                         "images/train/000001.png: does not decode"),
    "depth_truncated": (lambda r: (r / "depth/train/000001.png").write_bytes((r / "depth/train/000001.png")
                                                                             .read_bytes()[:200]),
                        "depth/train/000001.png: does not decode"),
    "rgb_pixels_changed": (lambda r: _repaint(r / "images/train/000001.png"),
                           "images/train/000001.png: its bytes differ from those written"),
    "mesh_byte_flipped": (lambda r: _flip(sorted((r / "meshes").glob("*.ply"))[0], -20),
                          "its bytes differ from those written"),
    "occlude_rate_nan": (lambda r: [_edit_text(p, '"occlude_rate":', '"occlude_rate":NaN,"x":')
                                    for p in (r / "annotations/train.json", _first_record(r))],
                         "annotations/train.json: cannot be read as JSON (NaN is not a JSON number)"),
    "occlude_rate_infinite": (lambda r: [_edit_text(p, '"occluded_rate":', '"occluded_rate":1e400,"y":')
                                         for p in (r / "annotations/train.json", _first_record(r))],
                              "occluded_rate is inf, not a finite fraction"),
    "split_file_null": (lambda r: (r / "annotations/val.json").write_text("null"),
                        "annotations/val.json: is a JSON null, not a COCO object"),
    "annotations_a_dict": (lambda r: _rewrite(r / "annotations/train.json",
                                              lambda d: d.update(annotations={"1": d["annotations"][0]})),
                           "annotations/train.json: annotations is dict, not a list"),
    "area_beyond_the_image": (lambda r: _rewrite(r / "annotations/train.json",
                                                 lambda d: d["annotations"][0].update(visible_area=10**9)),
                              "visible_area is 1000000000, not an integer in 0..12288"),
}


def _rewrite(path, fn):
    data = json.loads(path.read_text())
    fn(data)
    path.write_text(json.dumps(data))


def _flip(path, offset):
    data = bytearray(path.read_bytes())
    data[offset] ^= 0x55
    path.write_bytes(bytes(data))


def _repaint(path):
    from PIL import Image

    with Image.open(path) as im:
        pixels = np.asarray(im).copy()
    pixels[0, 0] = 255 - pixels[0, 0]
    Image.fromarray(pixels).save(path)  # a valid PNG of the right size: only the hash can tell


@pytest.mark.parametrize("name", sorted(CORRUPTIONS))
def test_each_corruption_fails_the_checker_naming_the_file(copy, name):
    damage, expected = CORRUPTIONS[name]
    damage(copy)
    report = checks.check_dataset(str(copy))
    assert not report.ok
    assert any(expected in v for v in report.all_violations), "\n".join(report.all_violations)


def test_the_checker_cli_exits_1_without_a_traceback_on_malformed_files(copy):
    CORRUPTIONS["annotations_a_dict"][0](copy)
    CORRUPTIONS["split_file_null"][0](copy)
    proc = subprocess.run([sys.executable, "-m", "pipeline.check", str(copy)], capture_output=True, text=True,
                          cwd=ROOT, timeout=300)
    assert proc.returncode == 1 and "Traceback" not in proc.stdout + proc.stderr
    assert "annotations/train.json: annotations is dict" in proc.stderr


# ---------------------------------------------------------------- merge

@pytest.mark.blender
@pytest.mark.parametrize("damage", ["truncated", "not_a_record", "damaged_png"])
def test_merge_refuses_a_corrupt_shard_record_before_writing(tiny_dataset, tmp_path, damage):
    shard = tmp_path / "shard"
    shutil.copytree(tiny_dataset, shard)
    record = _first_record(shard)
    if damage == "truncated":
        record.write_bytes(record.read_bytes()[:50])
    elif damage == "damaged_png":
        png = shard / json.loads(record.read_text())["image"]["file_name"]
        png.write_bytes(png.read_bytes()[:-30])
        record = png  # the error names the damaged file
    else:
        record.write_text('{"image": 3, "annotations": {}}')
    out = tmp_path / "merged"
    proc = subprocess.run([sys.executable, "-m", "pipeline.merge", str(out), str(shard)], capture_output=True,
                          text=True, cwd=ROOT, timeout=300)
    assert proc.returncode == 2
    assert str(record) in one_error_line(proc)
    assert not out.exists(), "merge wrote part of the output before refusing"


# ---------------------------------------------------------------- the trainer's commands

def _evaluate(*args):
    return subprocess.run([sys.executable, "-m", "train.evaluate", *map(str, args)], capture_output=True,
                          text=True, cwd=ROOT, timeout=300)


def _evaluate_here(capsys, *args):
    """``python -m train.evaluate`` in this process (through the command runner): torch loads once."""
    from pipeline.core.base.runner import run
    from train.evaluate import main

    rc = run(main, [str(a) for a in args])
    out = capsys.readouterr()
    return subprocess.CompletedProcess(args, rc, out.out, out.err)


@pytest.fixture
def toy(tmp_path):
    from train.data.toy import export_toy_dataset

    return export_toy_dataset(tmp_path / "toy", {"train": 2, "val": 3}, seed=1, size=64)


def test_evaluate_refuses_unreadable_instances_or_reports_them(toy, capsys):
    path = toy / "annotations" / "val.json"
    data = json.loads(path.read_text())
    n = len(data["annotations"])
    victim = data["annotations"][1]
    victim["visible_mask"]["counts"] = "\x7f\x7f not RLE"
    path.write_text(json.dumps(data))
    proc = _evaluate("--data", toy, "--split", "val")
    assert proc.returncode == 2
    line = one_error_line(proc)
    assert str(path) in line and f"annotation {victim['id']}" in line and "visible_mask does not decode" in line
    proc = _evaluate_here(capsys, "--data", toy, "--split", "val", "--skip-unreadable")
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert f"scoring {n - 1} of {n} instances (1 unreadable" in proc.stderr and "left out:" in proc.stderr


@pytest.mark.parametrize("damage, expected", [
    ("rgb", "does not decode"),
    ("truncated_json", "cannot be read as JSON"),
    ("nan_rate", "NaN is not a JSON number"),
])
def test_evaluate_names_a_damaged_image_or_annotation_file(toy, capsys, damage, expected):
    path = toy / "annotations" / "val.json"
    if damage == "rgb":
        im = json.loads(path.read_text())["images"][0]
        (toy / im["file_name"]).write_bytes(os.urandom(500))
    elif damage == "nan_rate":
        _edit_text(path, '"occlude_rate":', '"occlude_rate":NaN,"was":')
    else:
        path.write_bytes(path.read_bytes()[:-40])
    proc = _evaluate_here(capsys, "--data", toy, "--split", "val")
    assert proc.returncode == 2
    line = one_error_line(proc)
    assert expected in line and ("val.json" in line)


@pytest.fixture(scope="module")
def checkpoints(tmp_path_factory):
    """Damaged checkpoints: random bytes, a truncated real one, a pickle that runs code, another model's."""
    import pickle

    import torch

    folder = tmp_path_factory.mktemp("ckpt")
    (folder / "random.pt").write_bytes(os.urandom(4096))
    state = {"model": {f"layer{i}.weight": torch.zeros(2) for i in range(500)},
             "config": {"model": {"name": "vita_single_micro"}, "data": {"crop_size": 32}}}
    torch.save(state, folder / "other_model.pt")
    real = (folder / "other_model.pt").read_bytes()
    (folder / "truncated.pt").write_bytes(real[: len(real) // 2])

    class Evil:
        def __reduce__(self):
            return (os.system, ("touch " + str(folder / "pwned"),))

    (folder / "crafted.pt").write_bytes(pickle.dumps({"model": Evil(), "config": {}}, protocol=2))
    return folder


@pytest.mark.parametrize("name, expected", [
    ("random.pt", "not a readable trainer checkpoint"),
    ("truncated.pt", "not a readable trainer checkpoint"),
    ("crafted.pt", "refused for safety: it holds pickled Python objects or code (posix.system)"),
    ("other_model.pt", "its weights are not this model's"),
])
def test_damaged_checkpoints_exit_2_in_one_line(toy, checkpoints, capsys, name, expected):
    proc = _evaluate_here(capsys, "--checkpoint", checkpoints / name, "--data", toy, "--split", "val", "--device", "cpu")
    assert proc.returncode == 2
    line = one_error_line(proc)
    assert expected in line and name in line and len(line) < 600
    assert "weights_only" not in line and "Re-running" not in line  # never the advice that would run the code
    assert not (checkpoints / "pwned").exists(), "the crafted pickle ran code"
