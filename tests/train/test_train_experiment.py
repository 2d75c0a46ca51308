"""train.experiment end to end on tiny data, the CLIs' exit codes, bf16 autocast on CPU."""

import json
import math
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest
import torch
from PIL import Image

from pipeline.core.base.runner import run as run_command
from train.config import config_from_dict, dump_toml
from train.errors import InputError

REPO = Path(__file__).resolve().parents[2]


def run(*args, timeout=1800):  # generous: the machine running the tests may be loaded
    return subprocess.run([sys.executable, *args], cwd=REPO, capture_output=True, text=True, timeout=timeout)


def write_cfg(path, **train) -> Path:
    sections = {
        "model": {"name": "vita_dual_micro"},
        "data": {"crop_size": 32, "num_workers": 0},
        "optim": {"lr": 1e-3, "batch_size": 4, "warmup_steps": 1},
        "train": {"max_steps": 3, "log_every": 1, "eval_every": 2, "threads": 1, **train},
    }
    config_from_dict(sections, str(path))
    path.write_text(dump_toml(sections))
    return path


@pytest.mark.slow  # make test-fast's 5-minute budget (README 'Tests'); make test runs it
def test_experiment_on_an_export_reports_and_resumes(tiny_root, tmp_path):
    cfg = write_cfg(tmp_path / "t.toml")
    out = tmp_path / "exp"
    args = ["-m", "train.experiment", "--dataset", str(tiny_root), "--train-config", str(cfg), "--out", str(out)]
    proc = run(*args)
    assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-2000:]
    rd = out / "report"
    for name in ("README.md", "table.md", "table.txt", "eval.json", "curves.png", "contact_sheet.png",
                 "train_config.toml", "commands.sh"):
        assert (rd / name).is_file(), name
    ev = json.loads((rd / "eval.json").read_text())["results"]
    model = next(v for k, v in ev.items() if k != "amodal = visible")
    table = (rd / "table.md").read_text()
    assert f"| vita_dual_micro (this run) | {model['mIoU_A']:.2f} | {model['mIoU_V']:.2f} |" in table
    assert f"| amodal = visible | {ev['amodal = visible']['mIoU_A']:.2f} | 100.00 | 0.00 |" in table
    assert "| paper: ViTA-Seg dual head | 91.09 | 91.48 | 58.65 |" in table
    assert "train.fit --config" in (rd / "commands.sh").read_text()
    readme = (rd / "README.md").read_text()
    assert "CPU-tier bar: mIoU_A" in readme and "| train |" in readme
    Image.open(rd / "contact_sheet.png").verify()
    recs = [json.loads(x) for x in (out / "train" / "log.jsonl").read_text().splitlines()]
    train_recs = [r for r in recs if r["kind"] == "train"]
    assert train_recs and all(r["samples_per_s"] > 0 for r in train_recs)
    assert "samples/s" in (out / "logs" / "train.log").read_text()

    again = run(*args)
    assert again.returncode == 0, again.stderr[-2000:]
    assert "[train] done already" in again.stdout and "[evaluate] done already" in again.stdout
    state = json.loads((out / "experiment.json").read_text())
    assert state["stages"]["train"]["runs"] == 1 and state["stages"]["train"]["cpu_s"] > 0

    write_cfg(cfg, max_steps=5)  # same path, other contents: refused
    changed = run(*args)
    assert changed.returncode == 2
    assert f"train_config '{cfg}' (its content changed)" in changed.stderr and "Traceback" not in changed.stderr


@pytest.mark.slow
@pytest.mark.parametrize("jobs", [1, 2])
def test_experiment_renders_a_preset_with_held_out_models(tmp_path, jobs):
    preset = tmp_path / "p.toml"
    preset.write_text(textwrap.dedent("""
        [objects]
        count = [4, 5]
        models_per_family = 1
        [camera]
        width_px = 64
        height_px = 48
        [lighting]
        hdris = []
        area_lights = [1, 1]
        [render]
        samples = 1
        denoise = false
        [output]
        num_train = 2
        num_val = 1
    """))
    cfg = write_cfg(tmp_path / "t.toml", max_steps=2)
    out = tmp_path / "exp"
    proc = run("-m", "train.experiment", "--preset", str(preset), "--train-config", str(cfg), "--out", str(out),
               "--render-jobs", str(jobs))
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-2000:]
    assert (out / "dataset" / "annotations" / "val.json").is_file()
    counts = {s: len(json.loads((out / "dataset" / "annotations" / f"{s}.json").read_text())["images"])
              for s in ("train", "val")}
    assert counts == {"train": 2, "val": 1}
    readme = (out / "report" / "README.md").read_text()
    assert ", 0 shared" in readme
    commands = (out / "report" / "commands.sh").read_text()
    assert "pipeline/render.py --preset" in commands
    if jobs > 1:  # two shards side by side, then one merge; each shard logs on its own
        assert "--shard 1/2" in commands and "--shard 2/2" in commands and "pipeline.merge" in commands
        assert (out / "logs" / "render_2.log").is_file() and "[2/2] " in proc.stdout
        # a rerun finds every stage done and changes nothing; another --render-jobs is refused
        again = run("-m", "train.experiment", "--preset", str(preset), "--train-config", str(cfg), "--out", str(out),
                    "--render-jobs", "2", "--stages", "render")
        assert again.returncode == 0 and "done already" in again.stdout, again.stderr
        other = run("-m", "train.experiment", "--preset", str(preset), "--train-config", str(cfg), "--out", str(out),
                    "--render-jobs", "3")
        assert other.returncode == 2 and "render_jobs 2 -> 3" in other.stderr, other.stderr
    st = json.loads((out / "experiment.json").read_text())["stages"]
    assert st["render"]["done"] and st["render"]["cpu_s"] > 0


@pytest.mark.slow  # make test-fast's 5-minute budget (README 'Tests'); make test runs it
def test_experiment_bad_inputs_exit_2(tiny_root, tmp_path):
    cfg = write_cfg(tmp_path / "t.toml")
    cases = [
        (["--preset", "/no/preset.toml", "--train-config", str(cfg)], "preset not found: /no/preset.toml"),
        (["--dataset", str(tmp_path), "--train-config", str(cfg)], "no annotations/train.json"),
        (["--dataset", str(tiny_root), "--train-config", str(cfg), "--set-train", "optim.lr=-1"], "optim.lr must be > 0"),
        (["--dataset", str(tiny_root), "--train-config", str(cfg), "--stages", "train,paint"], "unknown stage(s) paint"),
        (["--preset", "presets/quick.toml", "--train-config", str(cfg), "--render-jobs", "0"],
         "--render-jobs: expected at least 1, got 0"),
    ]
    for extra, message in cases:
        proc = run("-m", "train.experiment", "--out", str(tmp_path / "e"), *extra)
        assert proc.returncode == 2, (extra, proc.stderr)
        assert message in proc.stderr and "Traceback" not in proc.stderr


@pytest.mark.slow  # make test-fast's 5-minute budget (README 'Tests'); make test runs it
def test_bad_checkpoint_and_annotation_files_exit_2_naming_them(tiny_root, tmp_path):
    bad_ckpt = tmp_path / "broken.pt"
    bad_ckpt.write_bytes(b"not a checkpoint")
    proc = run("-m", "train.evaluate", "--checkpoint", str(bad_ckpt), "--data", str(tiny_root))
    assert proc.returncode == 2 and f"{bad_ckpt}: not a readable trainer checkpoint" in proc.stderr
    assert "Traceback" not in proc.stderr
    ann = tmp_path / "a.json"
    ann.write_text("{ not json")
    proc = run("-m", "train.evaluate", "--ann", str(ann), "--images", str(tmp_path))
    assert proc.returncode == 2 and f"{ann}: cannot be read as JSON" in proc.stderr
    ann.write_text(json.dumps({"images": [{"id": 1, "file_name": "x.png", "height": 8, "width": 8}],
                               "annotations": [{"id": 3, "segmentation": [], "visible_mask": []}]}))
    proc = run("-m", "train.evaluate", "--ann", str(ann), "--images", str(tmp_path), "--format", "uoais")
    assert proc.returncode == 2 and "annotation 3: malformed (KeyError: 'image_id')" in proc.stderr


def test_the_runner_maps_only_bad_input_to_2(capsys):
    def bad_input(argv):
        raise InputError("data/x.json: broken")

    assert run_command(bad_input) == 2
    assert capsys.readouterr().err == "error: data/x.json: broken\n"

    def bug(argv):
        raise KeyError("a key deep in training")

    assert run_command(bug, what="training") == 1  # a failure: its traceback, then one line
    err = capsys.readouterr().err
    assert "Traceback" in err and err.splitlines()[-1] == "error: training failed: KeyError: 'a key deep in training'"
    code = ("from pipeline.core.base.runner import run\ndef main(argv):\n    raise ValueError('shape mismatch deep in training')\n"
            "raise SystemExit(run(main))")
    proc = run("-c", code)
    assert proc.returncode == 1 and "Traceback" in proc.stderr and "shape mismatch deep in training" in proc.stderr


def test_bf16_autocast_trains_on_cpu(tiny_root, tmp_path):
    """amp = bf16 on the CPU: bf16 activations where oneDNN has bf16 kernels (AVX512-BF16 / AMX),
    else fp32 with the note ``precision_note`` gives; weights stay fp32 either way."""
    from train.config import load_config
    from train.device import bf16_supported, precision_note
    from train.engine import Trainer

    cfg = write_cfg(tmp_path / "t.toml", max_steps=2, amp="bf16", device="cpu", eval_every=-1)
    config = load_config(cfg, [f'data.root="{tiny_root}"', f'train.out_dir="{tmp_path / "run"}"'])
    trainer = Trainer(config, log=False)
    dtypes = []
    trainer.model.encoder.blocks[0].attn.qkv.register_forward_hook(lambda m, i, o: dtypes.append(o.dtype))
    trainer.fit()
    cpu = torch.device("cpu")
    expected = torch.bfloat16 if bf16_supported(cpu) else torch.float32
    assert dtypes and all(d == expected for d in dtypes), (dtypes, precision_note(cpu, "bf16"))
    if not bf16_supported(cpu):
        assert "no bf16 support" in precision_note(cpu, "bf16")
    recs = [json.loads(x) for x in (tmp_path / "run" / "log.jsonl").read_text().splitlines()]
    assert all(math.isfinite(r["loss"]) for r in recs if r["kind"] == "train")
    assert all(p.dtype == torch.float32 for p in trainer.model.parameters())  # weights stay fp32
