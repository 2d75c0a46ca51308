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

from support import ROOT

from pipeline.core import checks
from pipeline.core.config import SceneConfig, config_to_dict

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
        lines = [line for line in err.splitlines() if line.startswith("error:")]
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
