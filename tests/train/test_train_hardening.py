"""The trainer keeps the renderer's promises (issue 25): a resume is of the same run or refused by
name, bad input is one line and exit 2 before any work, nothing is half-written.

The commands run in this process through the project's command runner (torch loads once), so
each case costs the validation it exercises, plus one tiny training run shared by the module.
"""

import json
import os
import pickle
import shutil

import pytest
import torch

from support import one_error_line

from pipeline.core.base.runner import run
from train import evaluate, export, fit, predict
from train import experiment
from train.checkpoint import load_checkpoint
from train.config import config_from_dict, dump_toml


def command(capsys, main, *args):
    """(exit code, stdout, stderr) of ``main`` run by the runner, as its command line would."""
    code = run(main, [str(a) for a in args])
    out = capsys.readouterr()
    return code, out.out, out.err


def refused(capsys, main, *args) -> str:
    code, _, err = command(capsys, main, *args)
    assert code == 2, err[-3000:]
    return one_error_line(err)


def path_filler(tmp_path):
    """For a bad-argument case: a function that puts paths under ``tmp_path`` for the words FILE
    (an existing file), DIR (an existing folder), NOWHERE and OUT (nothing there)."""
    (tmp_path / "file").write_text("x")
    (tmp_path / "dir").mkdir()
    paths = {"FILE": tmp_path / "file", "DIR": tmp_path / "dir", "NOWHERE": tmp_path / "none",
             "OUT": tmp_path / "m.onnx"}

    def fill(text: str) -> str:
        for word, path in paths.items():
            text = text.replace(word, str(path))
        return text
    return fill


def write_cfg(path, root, out, **sections) -> str:
    data = {
        "model": {"name": "vita_dual_micro"},
        "data": {"root": str(root), "crop_size": 32, "num_workers": 0},
        "optim": {"lr": 1e-3, "batch_size": 4, "warmup_steps": 1},
        "train": {"out_dir": str(out), "max_steps": 4, "log_every": 1, "eval_every": -1, "ckpt_every": 2},
    }
    for section, values in sections.items():
        data.setdefault(section, {}).update(values)
    config_from_dict(data, str(path))
    path.write_text(dump_toml(data))
    return str(path)


@pytest.fixture(scope="module")
def stopped_run(tiny_root, tmp_path_factory):
    """A run stopped after 2 of its 4 steps: (config path, run folder)."""
    folder = tmp_path_factory.mktemp("stopped")
    cfg = write_cfg(folder / "c.toml", tiny_root, folder / "run")
    assert run(fit.main, ["--config", cfg, "--stop-after", "2"]) == 0
    return cfg, folder / "run"


@pytest.fixture
def run_copy(stopped_run, tmp_path):
    """A private copy of the stopped run (its config pointing at the copy)."""
    cfg, folder = stopped_run
    dst = tmp_path / "run"
    shutil.copytree(folder, dst)
    text = open(cfg).read().replace(str(folder), str(dst))
    (tmp_path / "c.toml").write_text(text)
    return str(tmp_path / "c.toml"), dst


# ---------------------------------------------------------------- resume: the same run, or refused by name

@pytest.mark.parametrize("change, name", [
    ("optim.lr=1e-5", "optim.lr"),
    ("optim.batch_size=2", "optim.batch_size"),
    ("loss.kind=bce_dice", "loss.kind"),
    ("model.block=bilinear", "model.block"),
    ("augment.hflip=0.0", "augment.hflip"),
    ("train.seed=5", "train.seed"),
])
def test_a_resume_refuses_a_changed_setting_naming_it(run_copy, capsys, change, name):
    cfg, folder = run_copy
    before = {p: (folder / p).read_bytes() for p in ("config.toml", "config.json", "last.pt", "history.jsonl")}
    line = refused(capsys, fit.main, "--config", cfg, "--resume", "auto", "--set", change)
    assert "was made from other inputs" in line and name in line and "--allow-change" in line
    assert {p: (folder / p).read_bytes() for p in before} == before, "a refused resume wrote something"


def test_a_resume_refuses_another_dataset_and_accepts_the_same_bytes_moved(run_copy, tiny_root, tmp_path, capsys):
    from train.data.toy import export_toy_dataset

    cfg, folder = run_copy
    other = export_toy_dataset(tmp_path / "other", {"train": 12, "val": 4}, seed=4, size=64)
    line = refused(capsys, fit.main, "--config", cfg, "--resume", "auto", "--set", f"data.root={other}")
    assert f"data.root '{tiny_root}' -> '{other}' (other content)" in line
    # the same dataset under the old path, one annotation edited: its content is what counts
    edited = tmp_path / "edited"
    shutil.copytree(tiny_root, edited)
    ann = edited / "annotations" / "train.json"
    data = json.loads(ann.read_text())
    data["annotations"][0]["bbox"][0] += 1
    ann.write_text(json.dumps(data))
    line = refused(capsys, fit.main, "--config", cfg, "--resume", "auto", "--set", f"data.root={edited}")
    assert "data.root" in line and "other content" in line
    moved = tmp_path / "moved"
    shutil.copytree(tiny_root, moved)
    code, out, err = command(capsys, fit.main, "--config", cfg, "--resume", "auto", "--set", f"data.root={moved}")
    assert code == 0, err[-3000:]
    assert load_checkpoint(folder / "last.pt")["state"]["step"] == 4


def test_a_deliberate_change_is_applied_and_recorded_and_the_first_config_stays(run_copy, capsys):
    cfg, folder = run_copy
    first = (folder / "config.toml").read_bytes()
    code, out, err = command(capsys, fit.main, "--config", cfg, "--resume", "auto", "--set", "optim.lr=1e-5",
                             "--allow-change", "optim.lr")
    assert code == 0, err[-3000:]
    assert (folder / "config.toml").read_bytes() == first, "the run's first config was overwritten"
    history = [json.loads(x) for x in (folder / "history.jsonl").read_text().splitlines()]
    assert [h["event"] for h in history] == ["start", "resume"]
    assert history[1]["step"] == 2 and history[1]["changes"] == {"optim.lr": {"from": 1e-3, "to": 1e-5}}
    ckpt = load_checkpoint(folder / "last.pt")
    assert ckpt["config"]["optim"]["lr"] == 1e-5 and ckpt["fingerprint"]["optim.lr"] == 1e-5
    groups = ckpt["optimizer"]["param_groups"]
    assert all(g["initial_lr"] == 1e-5 and g["lr"] <= 1e-5 for g in groups)  # applied, not silently ignored
    # the next resume compares with the changed run: the old lr is now the change
    line = refused(capsys, fit.main, "--config", cfg, "--resume", "auto", "--set", "train.max_steps=6")
    assert "train.max_steps 4 -> 6" in line and "optim.lr" in line


def test_a_resume_into_another_runs_folder_is_refused(run_copy, stopped_run, tmp_path, capsys):
    cfg, folder = run_copy
    other = tmp_path / "other"
    shutil.copytree(stopped_run[1], other)  # another run's folder (its bytes happen to be the same)
    before = (folder / "last.pt").read_bytes()
    line = refused(capsys, fit.main, "--config", cfg, "--resume", other / "last.pt")
    assert f"holds another run ({folder / 'last.pt'})" in line and "--force" in line
    assert (folder / "last.pt").read_bytes() == before
    # one of the run's own step checkpoints continues the run
    code, _, err = command(capsys, fit.main, "--config", cfg, "--resume", folder / "checkpoints" / "step_0000002.pt")
    assert code == 0, err[-2000:]


def test_a_log_line_cut_short_by_a_kill_does_not_stop_the_resume(run_copy, capsys):
    cfg, folder = run_copy
    with open(folder / "log.jsonl", "a") as f:
        f.write('{"kind": "train", "step": 3, "lo')  # killed mid-append
    code, out, err = command(capsys, fit.main, "--config", cfg, "--resume", "auto")
    assert code == 0, err[-2000:]
    steps = [json.loads(x)["step"] for x in (folder / "log.jsonl").read_text().splitlines()
             if json.loads(x)["kind"] == "train"]
    assert steps == sorted(steps) and steps[-1] == 4


def test_allow_change_names_a_setting_a_resume_compares(run_copy, capsys):
    cfg, _ = run_copy
    line = refused(capsys, fit.main, "--config", cfg, "--resume", "auto", "--allow-change", "optim.learning_rate")
    assert "--allow-change optim.learning_rate" in line
    line = refused(capsys, fit.main, "--config", cfg, "--resume", "auto", "--allow-change", "data.num_workers")
    assert "--allow-change data.num_workers" in line and "not compared" in line


def test_a_new_run_into_a_folder_holding_one_is_refused(run_copy, capsys):
    cfg, folder = run_copy
    before = (folder / "last.pt").read_bytes()
    line = refused(capsys, fit.main, "--config", cfg)
    assert str(folder) in line and "--resume auto" in line
    assert (folder / "last.pt").read_bytes() == before


# ---------------------------------------------------------------- bad arguments: one line, exit 2, before any work

@pytest.mark.parametrize("name, args, expected", [
    ("fit", ["--stop-after", "-1"], "--stop-after: expected at least 1, got -1"),
    ("fit", ["--stop-after", "0"], "--stop-after: expected at least 1, got 0"),
    ("fit", ["--set", "train.out_dir=FILE/run"], "train.out_dir FILE/run: FILE is a file, not a folder"),
    ("fit", ["--resume", "NOWHERE/last.pt"], "checkpoint not found: NOWHERE/last.pt"),
    ("fit", ["--allow-change", "optim.lr"], "--allow-change: only with --resume"),
    ("fit", ["--set", "data.crop_size=1040"], "data.crop_size must be a multiple of 16 in 16..1024"),
    ("fit", ["--set", "loss.amodal_weight=0", "--set", "loss.occluded_weight=0"],
     "loss.amodal_weight must be > 0 (or, for a dual head, loss.occluded_weight > 0)"),
    ("fit", ["--set", "model.name=vita_single_micro", "--set", "loss.amodal_weight=0"], "loss.amodal_weight must be > 0"),
    ("export", ["--out", "DIR"], "--out DIR: is a folder; give a file name"),
    ("export", ["--out", "FILE/m.onnx"], "--out FILE/m.onnx: FILE is a file, not a folder"),
    ("export", ["--out", "OUT", "--opset", "999"], "--opset 999: the installed exporter writes opsets 18.."),
    ("export", ["--out", "OUT", "--opset", "-1"], "--opset -1: the installed exporter writes opsets 18.."),
    ("export", ["--out", "OUT", "--int8", "OUT"], "--int8 OUT: is the --out file"),
    ("export", ["--out", "OUT", "--int8", "FILE/q.onnx"], "--int8 FILE/q.onnx: FILE is a file, not a folder"),
    ("evaluate", ["--out", "FILE/eval.json"], "--out FILE/eval.json: FILE is a file, not a folder"),
    ("evaluate", ["--out", "DIR"], "--out DIR: is a folder"),
    ("evaluate", ["--batch-size", "0"], "--batch-size: expected at least 1, got 0"),
    ("evaluate", ["--crop-size", "20"], "--crop-size: expected a multiple of 16 in 16..1024, got 20"),
    ("evaluate", ["--crop-size", "100000"], "--crop-size: expected a multiple of 16 in 16..1024, got 100000"),
    ("evaluate", ["--crop-size", "1040"], "--crop-size: expected a multiple of 16 in 16..1024, got 1040"),
    ("evaluate", ["--max-images", "-3"], "--max-images: expected at least 0, got -3"),
    ("evaluate", ["--device", "gpu0"], "--device 'gpu0': expected auto, cpu, cuda, cuda:N or mps"),
    ("evaluate", ["--device", "cuda:99"], "--device cuda:99: this machine has "),
    ("fit", ["--set", "train.device=cuda:99"], "train.device cuda:99: this machine has "),
])
def test_a_bad_argument_is_refused_before_any_work_writing_nothing(name, args, expected, tiny_root, tmp_path,
                                                                   capsys, request):
    """fit, evaluate and export each name a bad argument in one line and exit 2 before they train,
    score or export: no run folder, no report, no model file."""
    fill = path_filler(tmp_path)
    given = tmp_path / "given"  # what the command line names besides the bad argument
    given.mkdir()
    if name == "fit":
        first = ["--config", write_cfg(given / "c.toml", tiny_root, tmp_path / "run")]
    elif name == "evaluate":
        first = ["--data", tiny_root]
    else:
        first = ["--checkpoint", request.getfixturevalue("stopped_run")[1] / "last.pt"]
    main = {"fit": fit.main, "evaluate": evaluate.main, "export": export.main}[name]
    code, out, err = command(capsys, main, *first, *map(fill, args))
    assert code == 2, err[-2000:]
    assert fill(expected) in one_error_line(err)
    assert "mIoU" not in out and "scoring" not in err and "exporting" not in err, "refused only after working"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["dir", "file", "given"]


@pytest.mark.parametrize("damage, expected", [
    ("missing", "is missing"),
    ("smaller", "is 32x32 pixels, its image entry says 64x64"),
    ("not_a_picture", "is not a readable picture"),
])
def test_fit_refusing_a_dataset_leaves_nothing_behind(tiny_root, tmp_path, capsys, damage, expected):
    from PIL import Image

    data = tmp_path / "data"
    shutil.copytree(tiny_root, data)
    im = json.loads((data / "annotations" / "train.json").read_text())["images"][0]
    path = data / im["file_name"]
    if damage == "missing":
        path.unlink()
    elif damage == "smaller":
        Image.new("RGB", (32, 32)).save(path)
    else:
        path.write_bytes(os.urandom(300))
    cfg = write_cfg(tmp_path / "c.toml", data, tmp_path / "run")
    line = refused(capsys, fit.main, "--config", cfg)
    assert str(path) in line and expected in line
    assert not (tmp_path / "run").exists(), "config.json / config.toml left behind by a refused run"


# ---------------------------------------------------------------- checkpoints: refused for safety, or for NaN

@pytest.fixture(scope="module")
def bad_checkpoints(stopped_run, tmp_path_factory):
    folder = tmp_path_factory.mktemp("bad")

    class Evil:
        def __reduce__(self):
            return (os.system, ("touch " + str(folder / "pwned"),))

    (folder / "crafted.pt").write_bytes(pickle.dumps({"model": Evil(), "config": {}}, protocol=2))
    ckpt = torch.load(stopped_run[1] / "last.pt", weights_only=True)
    ckpt["model"] = {k: torch.full_like(v, float("nan")) if v.is_floating_point() else v
                     for k, v in ckpt["model"].items()}
    torch.save(ckpt, folder / "nan.pt")
    ckpt = torch.load(stopped_run[1] / "last.pt", weights_only=True)
    torch.save({**ckpt, "format_version": 999}, folder / "newer.pt")
    torch.save({**ckpt, "format_version": "1"}, folder / "unknown.pt")
    return folder


def _crafted_line(line, path):
    assert str(path) in line and "refused for safety" in line and "pickled Python objects or code" in line
    assert "weights_only" not in line and "Re-running" not in line and len(line) < 400


def test_a_checkpoint_holding_code_is_refused_for_safety_by_every_command(bad_checkpoints, tiny_root, tmp_path,
                                                                          capsys):
    crafted = bad_checkpoints / "crafted.pt"
    cfg = write_cfg(tmp_path / "c.toml", tiny_root, tmp_path / "run")
    for main, args in [
        (evaluate.main, ["--checkpoint", crafted, "--data", tiny_root, "--device", "cpu"]),
        (export.main, ["--checkpoint", crafted, "--out", tmp_path / "m.onnx"]),
        (predict.main, ["--checkpoint", crafted, "--data", tiny_root, "--out", tmp_path / "p.json"]),
        (fit.main, ["--config", cfg, "--init-from", crafted]),
        (fit.main, ["--resume", crafted]),
        (fit.main, ["--config", cfg, "--set", f"model.pretrained={crafted}"]),
    ]:
        _crafted_line(refused(capsys, main, *args), crafted)
    assert not (bad_checkpoints / "pwned").exists(), "the crafted pickle ran code"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["c.toml"]


def test_non_finite_weights_are_refused_before_evaluating_exporting_or_resuming(bad_checkpoints, tiny_root,
                                                                                tmp_path, capsys):
    nan = bad_checkpoints / "nan.pt"
    cfg = write_cfg(tmp_path / "c.toml", tiny_root, tmp_path / "run")
    for main, args in [
        (evaluate.main, ["--checkpoint", nan, "--data", tiny_root, "--device", "cpu"]),
        (export.main, ["--checkpoint", nan, "--out", tmp_path / "m.onnx"]),
        (fit.main, ["--config", cfg, "--resume", nan]),
        (fit.main, ["--config", cfg, "--init-from", nan]),
    ]:
        code, out, err = command(capsys, main, *args)
        assert code == 2, err[-2000:]
        line = one_error_line(err)
        assert str(nan) in line and "NaN or infinite" in line
        assert "mIoU" not in out, "scored before refusing"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["c.toml"]


def test_a_checkpoint_of_a_newer_or_unknown_format_is_refused_by_every_command(bad_checkpoints, tiny_root,
                                                                               tmp_path, capsys):
    cfg = write_cfg(tmp_path / "c.toml", tiny_root, tmp_path / "run")
    for name, says in (("newer.pt", "written in checkpoint format 999 by a newer trainer; this one reads formats 1..1"),
                       ("unknown.pt", "format_version '1' is not a trainer checkpoint format")):
        ckpt = bad_checkpoints / name
        for main, args in [
            (evaluate.main, ["--checkpoint", ckpt, "--data", tiny_root, "--device", "cpu"]),
            (export.main, ["--checkpoint", ckpt, "--out", tmp_path / "m.onnx"]),
            (predict.main, ["--checkpoint", ckpt, "--data", tiny_root, "--out", tmp_path / "p.json", "--device", "cpu"]),
            (fit.main, ["--config", cfg, "--resume", ckpt]),
            (fit.main, ["--resume", ckpt]),
            (fit.main, ["--config", cfg, "--init-from", ckpt]),
        ]:
            line = refused(capsys, main, *args)
            assert f"{ckpt}: {says}" in line, line
    assert sorted(p.name for p in tmp_path.iterdir()) == ["c.toml"]


def test_a_diverging_run_stops_before_it_saves_nan_weights(tiny_root, tmp_path, capsys):
    cfg = write_cfg(tmp_path / "c.toml", tiny_root, tmp_path / "run", optim={"lr": 1e30, "clip_grad": 0.0},
                    train={"max_steps": 6, "ckpt_every": 1})
    code, out, err = command(capsys, fit.main, "--config", cfg)
    assert code == 1, err[-2000:]
    line = one_error_line(err)
    assert "training diverged at step 2: the gradient norm is nan" in line and "lower optim.lr" in line
    assert f"its last checkpoint {tmp_path / 'run' / 'last.pt'} is kept" in line
    from train.predictor import load_trained_model

    _, info = load_trained_model(tmp_path / "run" / "last.pt")  # refuses NaN weights: step 1's are finite
    assert info["step"] == 1


# ---------------------------------------------------------------- evaluate

def test_evaluate_names_an_image_smaller_than_its_entry(tiny_root, tmp_path, capsys):
    from PIL import Image

    data = tmp_path / "data"
    shutil.copytree(tiny_root, data)
    im = json.loads((data / "annotations" / "val.json").read_text())["images"][0]
    Image.new("RGB", (40, 30)).save(data / im["file_name"])
    line = refused(capsys, evaluate.main, "--data", data)
    assert f"image {data / im['file_name']} is 40x30 pixels, its entry says 64x64" in line
    code, out, err = command(capsys, evaluate.main, "--data", data, "--skip-unreadable")
    assert code == 0 and "left out:" in err and "mIoU_A" in out


def test_evaluate_max_images_says_how_many_instances_it_scores(tiny_root, tmp_path, capsys):
    coco = json.loads((tiny_root / "annotations" / "val.json").read_text())
    first = min(a["image_id"] for a in coco["annotations"])
    on_first = sum(a["image_id"] == first for a in coco["annotations"])
    total = len(coco["annotations"])
    assert 0 < on_first < total
    code, out, err = command(capsys, evaluate.main, "--data", tiny_root, "--max-images", "1",
                             "--out", tmp_path / "e.json")
    assert code == 0, err[-2000:]
    assert f"scoring {on_first} of {total} instances (0 unreadable, 0 with no visible pixels, " \
           f"{total - on_first} on images after the first 1 (--max-images 1))" in err
    report = json.loads((tmp_path / "e.json").read_text())
    assert report["instances"]["scored"] == on_first == report["results"]["amodal = visible"]["n_instances"]


# ---------------------------------------------------------------- export

def test_the_input_path_benchmark_takes_the_same_crop_size_cap():
    import subprocess
    import sys
    from pathlib import Path

    repo = Path(__file__).resolve().parents[2]
    proc = subprocess.run([sys.executable, "benchmarks/data.py", "--crop-size", "100000"], cwd=repo,
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode == 2 and "Traceback" not in proc.stderr
    assert "--crop-size: expected a multiple of 16 in 16..1024, got 100000" in proc.stderr


@pytest.mark.parametrize("change, says", [
    ({"crop_size": 100000}, "crop_size is 100000, not a multiple of 16 in 16..1024"),
    ({"crop_size": "224"}, "crop_size is '224', not a number"),
    ({"crop_pad": -1}, "crop_pad / crop_enlarge must be >= 0"),
    ({"threshold": 5}, "threshold is 5, not a probability in (0, 1)"),
    ({"threshold": float("nan")}, "threshold is nan, not a number"),
])
def test_an_exported_models_contract_outside_its_meaning_is_refused(change, says):
    from train.errors import InputError
    from train.predictor import contract_crop

    good = {"crop_size": 224, "crop_pad": 0.2, "crop_enlarge": 0.0, "threshold": 0.5}
    crop, threshold = contract_crop(good, "m.onnx")
    assert crop.size == 224 and threshold == 0.5
    with pytest.raises(InputError) as err:
        contract_crop({**good, **change}, "m.onnx")
    assert str(err.value).startswith(f"m.onnx: its contract's {says}")


def test_the_opset_range_is_the_installed_exporters():
    low, high = export.supported_opsets()
    assert low == 18 and high >= low  # torch's torchlib opset; onnxscript's converter decides the top


# ---------------------------------------------------------------- experiment

def test_experiment_refuses_a_dataset_and_a_preset_together(tiny_root, tmp_path, capsys):
    cfg = write_cfg(tmp_path / "c.toml", tiny_root, tmp_path / "run")
    line = refused(capsys, experiment.main, "--dataset", tiny_root, "--preset", "presets/quick.toml",
                   "--train-config", cfg, "--out", tmp_path / "exp")
    assert "--dataset" in line and "--preset" in line
    assert not (tmp_path / "exp").exists()


def test_an_image_that_breaks_while_training_is_one_line_from_a_worker(tiny_root, tmp_path, capsys):
    """A truncated picture passes the header check and fails in a DataLoader worker: the error
    still comes back as one line naming the image, not the worker's folded traceback."""
    data = tmp_path / "data"
    shutil.copytree(tiny_root, data)
    for im in json.loads((data / "annotations" / "train.json").read_text())["images"]:
        path = data / im["file_name"]
        path.write_bytes(path.read_bytes()[:120])  # the PNG header and size survive, the pixels do not
    cfg = write_cfg(tmp_path / "c.toml", data, tmp_path / "run", data={"num_workers": 1})
    line = refused(capsys, fit.main, "--config", cfg)
    assert "does not decode" in line and str(data / "images") in line and "DataLoader" not in line


def test_predict_names_an_image_smaller_than_its_entry_before_predicting(stopped_run, tiny_root, tmp_path, capsys):
    from PIL import Image

    data = tmp_path / "data"
    shutil.copytree(tiny_root, data)
    im = json.loads((data / "annotations" / "val.json").read_text())["images"][0]
    Image.new("RGB", (40, 30)).save(data / im["file_name"])
    line = refused(capsys, predict.main, "--checkpoint", stopped_run[1] / "last.pt", "--data", data,
                   "--out", tmp_path / "out" / "p.json", "--device", "cpu")
    assert f"image {data / im['file_name']} is 40x30 pixels, its image entry says 64x64" in line
    assert not (tmp_path / "out").exists()
