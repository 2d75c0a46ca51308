"""Fuzz: random ``--set`` values through the command lines, randomly damaged datasets through the checker.

The properties (issue 10, item 7): never a traceback; bad input is exit 2 with one error
line; and the checker never passes a dataset whose data a damage changed. Iterations are
bounded and seeded, so a failure reproduces; the dataset cases reuse the session's quick
render.
"""

import contextlib
import io
import json
import os
import random
import shutil
import subprocess
import sys

import pytest

from support import ROOT, error_lines

from pipeline.core.checks import checks
from pipeline.core.config.config import SceneConfig, config_to_dict

SEED = 20261214
KEYS = [(s, k) for s, values in config_to_dict(SceneConfig()).items() for k in values]


def random_value(rng: random.Random) -> str:
    """A ``--set`` value as a user might type it, hostile or not (TOML syntax or a bare word)."""
    choices = [
        lambda: str(rng.choice([0, 1, -1, 2, 7, 64, 10**6, 10**19, -(10**19)])),
        lambda: rng.choice(["nan", "inf", "-inf", "1e400", "-0.0", "0.5", "2.5", "1e-9", "3.0"]),
        lambda: rng.choice(["true", "false", "True", "yes", ""]),
        lambda: rng.choice(['"plastic"', '"can"', "'single_pass'", '"a\\nb"', '"\\u0000"', '"ünï"', "bare words"]),
        lambda: "[" + ", ".join(rng.choice(["1", "2.5", '"can"', "nan", "[]", "true"]) for _ in range(rng.randint(0, 3))) + "]",
        lambda: rng.choice(["[1,", "{a = 1}", "{ lo = 1, hi = 2 }", "1979-05-27", "07:32:00", "0x10", "1_000", "'''"]),
    ]
    return rng.choice(choices)()


def random_item(rng: random.Random) -> str:
    section, key = rng.choice(KEYS)
    r = rng.random()
    if r < 0.05:
        section = rng.choice(["bogus", "Render", ""])
    elif r < 0.1:
        key = rng.choice(["nonsense", "", "samples.x"])
    return f"{section}.{key}={random_value(rng)}" if rng.random() > 0.03 else rng.choice(["noequals", "=1", "a=b"])


def run_main(main, argv):
    err = io.StringIO()
    with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()):
        try:
            rc = main(argv)
        except SystemExit as exc:  # argparse's own usage errors
            rc = exc.code
    return rc, err.getvalue()


def test_random_set_values_never_crash_the_renderer_cli(tmp_path):
    from pipeline.cli import main

    not_a_folder = tmp_path / "file"  # a valid config stops at the output folder: nothing renders
    not_a_folder.write_text("x")
    rng = random.Random(SEED)
    outcomes = {0: 0, 2: 0}
    for _ in range(300):
        items = [random_item(rng) for _ in range(rng.randint(1, 3))]
        argv = ["--preset", os.path.join(ROOT, "presets", "quick.toml"), "--out", str(not_a_folder),
                *[f"--set={i}" for i in items]]
        rc, err = run_main(main, argv)  # an exception here is the bug this test is for
        assert rc == 2, (items, rc, err)
        lines = error_lines(err)
        assert len(lines) == 1 or "usage:" in err, (items, err)
        folder_error = "is a file, not a dataset folder" in err
        outcomes[0 if folder_error else 2] += 1
        if not folder_error and "usage:" not in err:
            assert "--set" in lines[0] or "command-line overrides" in lines[0], (items, lines[0])
    assert outcomes[0] >= 5 and outcomes[2] > 100, outcomes  # both valid and invalid values were drawn


def test_random_set_values_never_crash_the_trainer_config():
    from train.config import Config, ConfigError, config_to_dict as train_dict, load_config

    keys = [(s, k) for s, values in train_dict(Config()).items() for k in values]
    rng = random.Random(SEED + 1)
    bad = 0
    for _ in range(300):
        section, key = rng.choice(keys)
        item = f"{section}.{key}={random_value(rng)}"
        try:
            load_config(None, [item])
        except ConfigError as exc:
            assert str(exc).startswith("--set"), (item, exc)
            bad += 1
    assert bad > 100


def test_random_set_values_through_the_real_commands_exit_2_in_one_line(tmp_path):
    rng = random.Random(SEED + 2)
    for cmd in (["pipeline/render.py", "--preset", "presets/quick.toml", "--out", str(tmp_path / "o")],
                ["-m", "train.fit", "--config", "train/configs/toy.toml"] if os.path.exists(
                    os.path.join(ROOT, "train", "configs", "toy.toml")) else None):
        if cmd is None:
            continue
        for _ in range(1):
            item = f"{rng.choice(['render.samples', 'optim.lr', 'camera.width_px'])}={rng.choice(['nan', '[1,', 'x'])}"
            proc = subprocess.run([sys.executable, *cmd, "--set", item], capture_output=True, text=True, cwd=ROOT,
                                  timeout=300)
            assert proc.returncode == 2, (item, proc.stderr[-2000:])
            assert "Traceback" not in proc.stderr and proc.stderr.count("error:") == 1, proc.stderr[-2000:]
    assert not (tmp_path / "o").exists()


# ---------------------------------------------------------------- damaged datasets

def _data_files(root):
    """Files whose bytes are the data: images, depth, the meshes annotations use, records, split files."""
    out = []
    for sub in ("images", "depth", "records", "annotations"):
        for dirpath, _, files in os.walk(os.path.join(root, sub)):
            out += [os.path.join(dirpath, f) for f in files]
    used = set()
    for path in out:
        if path.endswith(".json") and "annotations" in path:
            used |= {a["mesh_file"] for a in json.load(open(path))["annotations"]}
    return sorted(out) + sorted(os.path.join(root, m) for m in used)


def _flip(rng, path):
    data = bytearray(open(path, "rb").read())
    start = 0
    if path.endswith(".json") and os.sep + "annotations" + os.sep in path:
        start = data.index(b'"categories"')  # info and licenses are metadata, not data
    i = rng.randrange(start, len(data))
    data[i] ^= rng.randrange(1, 256)
    open(path, "wb").write(bytes(data))
    return f"flipped byte {i} of {path}"


def _truncate(rng, path):
    data = open(path, "rb").read()
    open(path, "wb").write(data[: rng.randrange(0, len(data))])
    return f"truncated {path}"


def _entries(data):
    if "image" in data:
        return [data["image"], *data["annotations"]]
    return [*data["images"], *data["annotations"]]


def _leaves(obj, path=()):
    if isinstance(obj, dict):
        for k, v in obj.items():
            yield from _leaves(v, path + (k,))
    elif isinstance(obj, list):
        for i, v in enumerate(obj):
            yield from _leaves(v, path + (i,))
    else:
        yield path, obj


def _json_edit(rng, path, kind):
    data = json.load(open(path))
    entry = rng.choice(_entries(data))
    if kind == "drop_key":
        key = rng.choice(sorted(entry))
        del entry[key]
        what = f"dropped {key!r}"
    else:
        numbers = [(p, v) for p, v in _leaves(entry) if isinstance(v, (int, float)) and not isinstance(v, bool)]
        p, old = rng.choice(numbers)
        candidates = [v for v in (old + 1, -1, 0, 10**9, 1e308, -old - 0.5, "7", None, [], True) if v != old
                      or type(v) is not type(old)]
        new = rng.choice([v for v in candidates if not (v == old and isinstance(v, (int, float)))])
        target = entry
        for k in p[:-1]:
            target = target[k]
        target[p[-1]] = new
        what = f"replaced {'.'.join(map(str, p))} = {old!r} by {new!r}"
    with open(path, "w") as fh:
        json.dump(data, fh)
    return f"{what} in {path}"


@pytest.mark.parametrize("batch", range(3))
def test_randomly_damaged_datasets_never_pass_the_checker(quick_dataset, tmp_path, batch):
    rng = random.Random(SEED + 100 + batch)
    for n in range(12):
        root = tmp_path / f"d{n}"
        shutil.copytree(quick_dataset, root, ignore=shutil.ignore_patterns("check"))
        files = _data_files(str(root))
        kind = rng.choice(["flip", "flip", "truncate", "drop_key", "number"])
        if kind in ("drop_key", "number"):
            path = rng.choice([f for f in files if f.endswith(".json")])
            what = _json_edit(rng, path, kind)
        else:
            what = (_flip if kind == "flip" else _truncate)(rng, rng.choice(files))
        report = checks.check_dataset(str(root))  # an exception here is the bug this test is for
        assert not report.ok, f"the checker passed a damaged dataset: {what}"
        if n == 0:
            proc = subprocess.run([sys.executable, "-m", "pipeline.check", str(root), "--no-pictures"],
                                  capture_output=True, text=True, cwd=ROOT, timeout=300)
            assert proc.returncode == 1 and "Traceback" not in proc.stdout + proc.stderr, (what, proc.stderr[-2000:])
        shutil.rmtree(root)


# ---------------------------------------------------------------- the trainer's configs and commands

TRAIN_CONFIGS = sorted(os.path.join(ROOT, "train", "configs", n) for n in os.listdir(os.path.join(ROOT, "train", "configs"))
                       if n.endswith(".toml"))


def one_line_or_clean(rc, err, what):
    """The outcome a command may have: a clean run (0), or bad input in one line (2); no traceback."""
    assert "Traceback" not in err, (what, err[-3000:])
    assert rc in (0, 2), (what, rc, err[-3000:])
    if rc == 2:
        assert len(error_lines(err)) == 1, (what, err[-3000:])


def mutate_toml(rng: random.Random, text: str) -> tuple[str, str]:
    """One random edit of a TOML file's text: a value replaced, a line dropped, doubled or renamed."""
    lines = text.splitlines()
    assigned = [i for i, line in enumerate(lines) if "=" in line and not line.lstrip().startswith("#")]
    headers = [i for i, line in enumerate(lines) if line.startswith("[")]
    kind = rng.choice(["value", "value", "value", "drop", "double", "unknown_key", "rename_section", "junk"])
    if kind == "value" and assigned:
        i = rng.choice(assigned)
        lines[i] = lines[i].split("=", 1)[0] + "= " + random_value(rng)
    elif kind == "drop" and lines:
        del lines[rng.randrange(len(lines))]
    elif kind == "double" and assigned:
        i = rng.choice(assigned)
        lines.insert(i, lines[i])
    elif kind == "unknown_key" and headers:
        lines.insert(rng.choice(headers) + 1, f"{rng.choice(['lr', 'nonsense', 'batch'])} = {random_value(rng)}")
    elif kind == "rename_section" and headers:
        lines[rng.choice(headers)] = rng.choice(["[optimizer]", "[Model]", "[]", "[train.sub]", "[[data]]"])
    else:
        lines.insert(rng.randrange(len(lines) + 1), rng.choice(["\x00", "= 3", "[", "key", "a.b.c = 1", "\ufeff"]))
    return "\n".join(lines) + "\n", kind


@pytest.fixture(scope="module")
def empty_dataset(tmp_path_factory):
    """A dataset in the project's layout whose splits hold no instance: a valid config stops at
    "fewer training instances than one optimiser step needs" (exit 2) before any model is built."""
    from train.data.toy import export_toy_dataset

    root = export_toy_dataset(tmp_path_factory.mktemp("empty"), {"train": 1, "val": 1}, seed=0, size=32)
    for split in ("train", "val"):
        path = root / "annotations" / f"{split}.json"
        data = json.loads(path.read_text())
        data["annotations"] = []
        path.write_text(json.dumps(data))
    return root


def test_random_mutations_of_the_shipped_train_configs_exit_2_in_one_line(tmp_path, empty_dataset):
    import torch

    from pipeline.core.base.runner import run
    from train import fit

    rng = random.Random(SEED + 3)
    threads = torch.get_num_threads()
    outcomes = {}
    try:
        for n in range(120):
            source = rng.choice(TRAIN_CONFIGS)
            text = open(source).read()
            for _ in range(rng.randint(1, 3)):
                text, kind = mutate_toml(rng, text)
            path = tmp_path / f"c{n}.toml"
            path.write_text(text)
            out = tmp_path / f"run{n}"
            argv = ["--config", str(path), "--set", f"train.out_dir={out}", "--set", "train.threads=1"]
            for item in (f"data.root={empty_dataset}", "data.format=amodal_studio", "data.train_ann=", "data.val_ann=",
                         "data.train_images=", "data.val_images=", "model.pretrained=", "model.init_from="):
                argv += ["--set", item]  # the shipped configs' own data and weights are not in this repository
            rc, err = run_main(lambda a: run(fit.main, a), argv)  # an exception here is the bug this test is for
            one_line_or_clean(rc, err, (os.path.basename(source), text))
            assert rc == 2, (os.path.basename(source), text, err)  # the empty dataset refuses every valid config
            assert not out.exists(), ("a refused run wrote", text)
            line = next(x for x in err.splitlines() if x.startswith("error:"))
            outcomes["valid" if "fewer than one optimiser step" in line else "invalid"] = outcomes.get(
                "valid" if "fewer than one optimiser step" in line else "invalid", 0) + 1
    finally:
        torch.set_num_threads(threads)
    assert outcomes.get("valid", 0) >= 5 and outcomes.get("invalid", 0) >= 30, outcomes


def _values(tmp_path, tiny_root, train_cfg):
    """Argument values of each kind a careless or hostile user might pass."""
    (tmp_path / "file.txt").write_text("not json")
    (tmp_path / "folder").mkdir(exist_ok=True)
    (tmp_path / "garbage.pt").write_bytes(os.urandom(512))
    (tmp_path / "garbage.onnx").write_bytes(os.urandom(512))
    t = str(tmp_path)
    paths = [f"{t}/none.pt", f"{t}/file.txt", f"{t}/folder", f"{t}/file.txt/under", f"{t}/garbage.pt",
             f"{t}/garbage.onnx", str(tiny_root), str(train_cfg), "presets/quick.toml", ""]
    return {
        "path": paths,
        "out": [f"{t}/folder", f"{t}/file.txt", f"{t}/file.txt/under", "", "FRESH"],
        "int": ["-1", "0", "1", "2", "999", "x", "1e400", ""],
        "float": ["-1", "0", "0.5", "2", "nan", "inf", "x"],
        "word": ["auto", "cpu", "cuda:7", "val", "nosplit", "onnxruntime", "eager", "compile", "c2f", "vita", "amodal",
                 "visible", "kins2020", "uoais", "x", "", "render,paint", "render"],
        "set": ["optim.lr=nan", "optim.lr=1e-5", "bogus.key=1", "noequals", "train.max_steps=1", "data.crop_size=20",
                "optim.lr", "render.samples=2", "train.device=gpu"],
    }


# Each command: its flags with the kind of value they take, a base command line (nearly valid:
# evaluate's scores the baseline, fit's stops at the empty dataset, experiment's runs only its
# render stage on an existing export) and the flags a mutation keeps, so no draw trains a model.
COMMANDS = {
    "evaluate": ({"--checkpoint": "path", "--backend": "word", "--data": "path", "--split": "word", "--ann": "path",
                  "--images": "path", "--format": "word", "--protocol": "word", "--crop-enlarge": "float",
                  "--crop-size": "int", "--crop-on": "word", "--device": "word", "--batch-size": "int",
                  "--max-images": "int", "--out": "out", "--skip-unreadable": "switch"},
                 ["--data", "TINY", "--split", "val", "--device", "cpu"], ()),
    "export": ({"--checkpoint": "path", "--out": "out", "--opset": "int", "--int8": "out", "--no-verify": "switch"},
               ["--checkpoint", "GARBAGE", "--out", "FRESH"], ()),
    "predict": ({"--checkpoint": "path", "--data": "path", "--split": "word", "--ann": "path", "--images": "path",
                 "--format": "word", "--detections": "path", "--visible": "path", "--yolo": "path",
                 "--score-threshold": "float", "--out": "out", "--device": "word", "--batch-size": "int",
                 "--backend": "word"},
                ["--checkpoint", "GARBAGE", "--data", "TINY", "--out", "FRESH"], ()),
    "fit": ({"--config": "path", "--set": "set", "--resume": "path", "--init-from": "path", "--stop-after": "int",
             "--allow-change": "word"},
            ["--config", "CFG", "--set", "train.out_dir=FRESH"], ()),
    "experiment": ({"--preset": "path", "--dataset": "path", "--train-config": "path", "--out": "out",
                    "--render-set": "set", "--render-jobs": "int", "--set-train": "set", "--stages": "word"},
                   ["--dataset", "TINY", "--train-config", "CFG", "--out", "FRESH", "--stages", "render"], ("--stages",)),
}


def _mutated_argv(rng, name, values, fresh):
    flags, base, kept = COMMANDS[name]
    pairs, i = [], 0
    while i < len(base):
        pairs.append([base[i], base[i + 1]] if flags[base[i]] != "switch" else [base[i]])
        i += len(pairs[-1])
    for _ in range(rng.randint(1, 3)):
        op = rng.choice(["replace", "replace", "drop", "add"])
        if op == "replace" and pairs:
            pair = rng.choice(pairs)
            if len(pair) == 2:
                choices = values[flags[pair[0]]]
                pair[1] = rng.choice([c for c in choices if not (pair[0] == "--stages" and c == "")] or choices)
        elif op == "drop" and pairs:
            victim = rng.randrange(len(pairs))
            if pairs[victim][0] not in kept:
                del pairs[victim]
        else:
            flag = rng.choice(sorted(set(flags) - set(kept)))
            pairs.append([flag] if flags[flag] == "switch" else [flag, rng.choice(values[flags[flag]])])
    return [v.replace("FRESH", fresh) for pair in pairs for v in pair]


@pytest.mark.parametrize("name", sorted(COMMANDS))
def test_random_argv_through_the_trainer_commands_exit_0_or_2_in_one_line(tmp_path, empty_dataset, name):
    import importlib

    from pipeline.core.base.runner import run

    main = importlib.import_module(f"train.{name}").main
    rng = random.Random(f"{SEED}-{name}")
    tiny = empty_dataset.parent / "tiny"
    if not tiny.exists():
        from train.data.toy import export_toy_dataset

        export_toy_dataset(tiny, {"train": 2, "val": 2}, seed=2, size=32)
    cfg = tmp_path / "train.toml"  # valid; data.root is the empty dataset, so a run stops before training
    cfg.write_text(f'[model]\nname = "vita_dual_micro"\n[data]\nroot = "{empty_dataset}"\nformat = "amodal_studio"\n'
                   f'crop_size = 32\nnum_workers = 0\n[train]\nmax_steps = 2\nthreads = 1\n')
    values = _values(tmp_path, tiny, cfg)
    values = {k: [v.replace("TINY", str(tiny)) for v in vs] for k, vs in values.items()}
    COMMANDS_BASE = {"TINY": str(tiny), "GARBAGE": str(tmp_path / "garbage.pt"), "CFG": str(cfg)}
    outcomes = {0: 0, 2: 0}
    for n in range(40):
        fresh = str(tmp_path / f"fresh{n}" / "out")
        argv = [COMMANDS_BASE.get(a, a) for a in _mutated_argv(rng, name, values, fresh)]
        rc, err = run_main(lambda a: run(main, a), argv)  # an exception here is the bug this test is for
        one_line_or_clean(rc, err, argv)
        outcomes[rc] += 1
        if rc == 2:
            assert not os.path.exists(os.path.dirname(fresh)), ("a refused command wrote", argv)
    assert outcomes[2] >= 10, outcomes
