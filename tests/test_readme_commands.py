"""Every command in README.md and docs/*.md runs as written, in order, in a fresh copy of the repository.

The commands are the lines of the pages' ```bash and ```sh blocks (a trailing backslash joins
lines; comment lines and ``NAME=value`` lines, kept for the lines after them, are not
commands). One copy of the working tree's files (tracked and untracked, nothing git ignores:
no ``out/``, ``.blender-deps/`` or ``build/``) serves all pages, README first, so the docs may
use what the README made (``out/quick``). Its ``.venv`` is this checkout's, as after ``make
setup``; ``python`` and ``pytest`` are that environment's (an activated venv) and ``blender`` is
the real Blender program (``shared/tools/real-blender``).

Short commands run for real and must exit 0. The commands in :data:`NOT_RUN` (a long render,
training, a GPU, a cluster, data from elsewhere, or the output of one of those) are only
parse-checked, never counted as run: a Python command's own argument parser must accept its
arguments (the command is started and stopped right after ``parse_args``, before any work), a
``make`` target must expand with ``make -n`` and its Python lines parse, a pytest command must
collect, ``blender --command`` must know its subcommand. A command this file does not know and
that takes longer than ``SHORT_S`` fails: list it in :data:`NOT_RUN` with its reason.

Cost: the short commands render the quick preset twice (bpy module and Blender program), vendor
the Blender program's packages, check, convert and make the toy set: about 2-4 minutes on 2 cores.
"""

from __future__ import annotations

import json
import os
import re
import shlex
import shutil
import stat
import subprocess
import sys
import textwrap
import time

import pytest

from support import ROOT

PAGES = ("README.md", *sorted(f"docs/{f}" for f in os.listdir(os.path.join(ROOT, "docs")) if f.endswith(".md")))
SHORT_S = 300  # a command not in NOT_RUN must finish within this, s

_TOY_FIT = "it trains 300 steps (minutes on 2 cores)"
_NEEDS_FIT = "it reads runs/toy/last.pt, which the toy training writes (not run: " + _TOY_FIT + ")"
_GPU_SET = "the paper's set-up: 583 images at 640x480 and a ViT-B on a GPU (hours)"

# {command as the page writes it, whitespace collapsed and comment dropped: why it is not run}
NOT_RUN = {
    "python -m train.fit --config train/configs/synthetic.toml --depth ideal": "a ViT-B training run on an export",
    "python -m train.fit --config train/configs/synthetic.toml --depth sensor": "a ViT-B training run on an export",
    "python -m train.fit --config train/configs/synthetic.toml --depth sensor --init-from runs/synthetic_dual/last.pt":
        "a ViT-B training run from another run's checkpoint",
    "python -m train.experiment --preset presets/experiment_cpu.toml --train-config train/configs/experiment_cpu.toml "
    "--out runs/exp_rgbd --render-jobs 2 --depth-inputs none,ideal,sensor --sensor-profile azure_kinect_nfov_unbinned "
    "--sensor-profile realsense_d435 --sensor-profile ensenso_n35":
        "three 150-image renders and five 2000-step trainings (about 2 h on 2 idle cores)",
    "python -m train.experiment --preset presets/experiment_cpu.toml --train-config train/configs/experiment_cpu.toml "
    "--out runs/exp_rgbd_tof_d435 --render-jobs 2 --depth-inputs none,ideal,sensor "
    "--sensor-profile azure_kinect_nfov_unbinned --sensor-profile realsense_d435":
        "two 150-image renders and four 2000-step trainings (54 minutes on 2 idle cores)",
    "python -m train.experiment --dataset out/dataset --train-config train/configs/experiment_cpu.toml "
    "--out runs/exp_rgbd_b --depth-inputs none,ideal,sensor": "three 2000-step trainings on a sensor-depth export",
    "python -m train.experiment --preset presets/experiment_cpu.toml --train-config train/configs/experiment_cpu.toml "
    "--out runs/exp_rgbd_reduced --render-jobs 2 --render-set output.num_train=40 --render-set output.num_val=12 "
    "--set-train train.max_steps=300 --set-train train.eval_every=-1 --depth-inputs none,ideal,sensor "
    "--sensor-profile azure_kinect_nfov_unbinned --sensor-profile realsense_d435 --sensor-profile ensenso_n35":
        "three 52-image renders (one with a 1280x1024 IR pair per image) and five trainings (37 minutes on 2 cores)",
    "python pipeline/render.py --preset presets/default.toml --out out/d435 --set depth_sensor.kind=active_stereo":
        "it renders 4 images at 640x480 with the IR pair (minutes)",
    "python benchmarks/stereo_plane.py": "it renders 8 IR pairs, two of them at 1280x1024 (minutes)",
    "python benchmarks/stereo_cost.py --images 3": "it renders 3 default-preset images and their IR pairs (minutes)",
    "python benchmarks/depth_sensors.py bin --images 1 --rounds 3 --profiles azure_kinect_nfov_unbinned,realsense_d435":
        "it renders a default-preset image nine times, three with its IR pair (6 minutes on 2 idle cores)",
    "python benchmarks/depth_sensors.py bin --images 1 --profiles ensenso_n35":
        "it renders a default-preset image twice, once with a 1280x1024 IR pair (an hour on a loaded machine)",
    "python benchmarks/stereo_plane.py --profiles realsense_d435,ensenso_n35 --ambient 0,0.5,2,8 --distances 0.8":
        "it renders 8 IR pairs, four of them at 1280x1024 (tens of minutes)",
    ".venv/bin/python benchmarks/occlusion_target.py measure --seed 2025 --num 120 --candidates 6 --first 5":
        "600 candidate drops' physics and mask passes (hours on 2 cores)",
    ".venv/bin/python benchmarks/occlusion_target.py measure --seed 7 --num 120 --candidates 6 --first 5":
        "600 candidate drops' physics and mask passes (hours on 2 cores)",
    ".venv/bin/python benchmarks/occlusion_target.py summary --seed 2025 --seed 7 --out docs/occlusion_target.json":
        "it summarises the two measure runs above (out/occlusion_target/)",
    ".venv/bin/python benchmarks/occlusion_target.py effects --seed 2025 --seed 7 --candidates 6 --targets vita_simdata":
        "it reads the two measure runs above (out/occlusion_target/)",
    ".venv/bin/python benchmarks/occlusion_cost.py --num 16 --rounds 1": "a benchmark: 32 images of the vita_simdata preset",
    ".venv/bin/python benchmarks/occlusion_cost.py --num 16 --rounds 2":
        "it renders 64 photoreal images, targeted and untargeted (hours on 2 cores)",
    "make demo": "it renders 4 images at 640x480 (minutes)",
    "make test": "it is the whole test suite, which CI runs itself",
    "AMODAL_TEST_CPU_TIMES=out/test-times.tsv .venv/bin/python -m pytest tests -q -m not slow --durations=50":
        "it is make test-fast, timed (minutes)",
    "make pictures": "it renders the default preset and the user-objects image at full size (minutes)",
    ".venv/bin/python benchmarks/user_objects.py out/objects --render": "it renders a 640x480 image at 32 samples",
    ".venv/bin/python pipeline/render.py --preset presets/vita_simdata.toml --out out/shards/$SLURM_ARRAY_TASK_ID "
    "--shard $SLURM_ARRAY_TASK_ID/16": "a SLURM array task (583 images over 16 tasks)",
    ".venv/bin/python -m pipeline.merge out/vita_simdata out/shards/*": "it merges the SLURM tasks' shards",
    ".venv/bin/python -m train.fit --config train/configs/toy.toml": _TOY_FIT,
    "python -m train.fit --config train/configs/toy.toml": _TOY_FIT,
    ".venv/bin/python -m train.evaluate --checkpoint runs/toy/last.pt --data data/toy --out runs/toy/eval.json":
        _NEEDS_FIT,
    "python -m train.evaluate --checkpoint runs/toy/last.pt --data data/toy --out runs/toy/eval.json": _NEEDS_FIT,
    ".venv/bin/python -m train.predict --checkpoint runs/toy/last.pt --data data/toy --split val --out "
    "runs/toy/val.json": _NEEDS_FIT,
    "python -m train.predict --checkpoint runs/toy/last.pt --data data/toy --split val --out "
    "runs/toy/val_results.json": _NEEDS_FIT,
    "python -m train.export --checkpoint runs/toy/last.pt --out runs/toy/model.onnx": _NEEDS_FIT,
    ".venv/bin/python -m train.fit --config train/configs/cocoa.toml": "it needs COCOA and the MAE weights (GPU hours)",
    ".venv/bin/python pipeline/render.py --preset presets/vita_simdata.toml --out out/dataset":
        "583 images at 640x480 (hours on 2 cores)",
    ".venv/bin/python -m train.fit --config train/configs/synthetic.toml --init-from runs/cocoa_dual/last.pt":
        "it needs the COCOA-trained model and the export the two commands above make",
    "python -m train.fit --config train/configs/synthetic.toml --init-from runs/cocoa_dual/last.pt":
        "it needs a COCOA-trained model and an exported dataset",
    ".venv/bin/python -m train.experiment --preset presets/experiment_cpu.toml --train-config "
    "train/configs/experiment_cpu.toml --out runs/exp_cpu --render-jobs 2": "the CPU tier end to end (about 35 minutes)",
    "python -m train.experiment --preset presets/experiment_cpu.toml --train-config train/configs/experiment_cpu.toml "
    "--out runs/exp_cpu --render-jobs 2": "the CPU tier end to end (about 35 minutes)",
    ".venv/bin/python -m train.experiment --preset presets/vita_simdata.toml --train-config "
    "train/configs/experiment_gpu.toml --out runs/exp_gpu": _GPU_SET,
    "python -m train.experiment --preset presets/vita_simdata.toml --train-config train/configs/experiment_gpu.toml "
    "--out runs/exp_gpu --set-train model.pretrained=weights/mae_pretrain_vit_base.pth": _GPU_SET + ", MAE weights",
    "python -m train.experiment --dataset out/dataset --train-config train/configs/experiment_cpu.toml --out runs/exp_b":
        "it trains on an export you already have (out/dataset)",
    "python -m train.fit --config train/configs/cocoa.toml": "it needs COCOA and the MAE weights",
    "python -m train.fit --config train/configs/synthetic.toml --set optim.batch_size=16 --set train.out_dir=runs/b16":
        "it trains on an exported dataset for hours",
    "python -m train.fit --config train/configs/synthetic.toml --resume auto": "it continues such a training run",
    "torchrun --nproc_per_node 4 -m train.fit --config train/configs/synthetic.toml": "four GPUs",
    "python -m train.evaluate --checkpoint runs/synthetic_dual/last.pt --data out/dataset --split val --out eval.json":
        "it needs a trained synthetic model",
    "python -m train.evaluate --checkpoint runs/kins_dual/last.pt --ann data/KINS/update_test_2020.json --images "
    "data/KINS/testing/image_2 --protocol c2f": "it needs KINS and a KINS-trained model",
    "python -m train.export --checkpoint runs/synthetic_dual/last.pt --out model.onnx --int8 model.int8.onnx":
        "it needs a trained synthetic model",
    "python -m pytest tests/train -q": "the trainer's tests (minutes)",
    ".venv/bin/python -m blender_addon.build": "it builds and validates four extension zips (minutes; fetches wheels)",
    "blender --command extension install-file -r user_default -e dist/amodal_studio-0.1.0-linux_x64.zip":
        "it installs the zip the build writes into Blender's user settings",
    ".venv/bin/python benchmarks/occlusion_mix.py --mix preset --mix slim --num 60 --seeds 2025,7 --per-family "
    "--set objects.family_weights=[] --tag _alike":
        "a benchmark: 240 images of 15-20 objects (an hour on 2 cores)",
    ".venv/bin/python benchmarks/occlusion_mix.py --mix mix_50 --mix tubes_50 --num 20 --seeds 2025 --per-family":
        "a benchmark: 40 images of 15-20 objects (minutes)",
    "python benchmarks/render_cost.py": "a benchmark: 3 default scenes rendered several ways",
    "python benchmarks/calibrated_camera.py --num 2 --factors 1,2 --set render.samples=16":
        "a benchmark: 4 images at 640x480 through the calibrated camera",
    "python benchmarks/render_cost.py --scenes 1 --memory-scenes 10": "a benchmark: 11 default scenes",
    **{f"python pipeline/render.py --preset presets/default.toml --num 583 --out out/s/{k} --shard {k}/4":
       "146 images at 640x480" for k in range(1, 5)},
    "python -m pipeline.merge out/dataset out/s/1 out/s/2 out/s/3 out/s/4": "it merges the four shards above",
    ".venv/bin/python tests/addon/picture.py browser docs/browser.png --dataset out/pictures/dataset":
        "a session of the real Blender GUI (minutes) on make pictures' dataset",
    ".venv/bin/python tests/addon/picture.py scene docs/scene.png --preset presets/default.toml":
        "a session of the real Blender GUI (minutes)",
    "python -m train.fit --config train/configs/synthetic.toml --resume auto --set optim.lr=1e-6 --allow-change "
    "optim.lr": "it continues a synthetic training run",
    "bash benchmarks/gpu_check.sh --out gpu_report": "every GPU measurement, on a CUDA machine",
    "bash benchmarks/gpu_check.sh --dry-run --out /tmp/gc": "the GPU check's every step on the CPU (minutes)",
    "python -m train.predict --checkpoint model.onnx --ann frames.json --images frames --visible "
    "segmenter_results.json --score-threshold 0.5 --out amodal_results.json":
        "it needs an exported model, a robot's frames and a segmenter's results",
    "python -m train.predict --checkpoint model.onnx --ann frames.json --images frames --yolo "
    "runs/segment/predict/labels --score-threshold 0.5 --out amodal_results.json":
        "it needs an exported model, a robot's frames and a YOLO run's labels",
    "pip install -r requirements-farm.txt": "it would install into the shared environment (make setup installs it)",
    "python -m pipeline.farm --preset presets/default.toml --num 583 --out out/farm --shards 8":
        "583 images at 640x480 on Ray",
    "python -m pipeline.farm --preset presets/default.toml --num 583 --out out/farm --shards 8 --address auto "
    "--cpus-per-shard 4 --gpus-per-shard 1 --retries 3": "an existing Ray cluster with GPUs",
    "python -m pipeline.farm --preset presets/default.toml --num 50000 --out /shared/amodal/big --shards 64 "
    "--address HEAD:6379 --cpus-per-shard 16 --shard-timeout 86400": "a 64-shard run on a multi-node cluster",
    ".venv/bin/python pipeline/render.py --preset presets/default.toml --num 50000 --out "
    "out/shards/$SLURM_ARRAY_TASK_ID --shard $SLURM_ARRAY_TASK_ID/$N": "a SLURM array task of a 50,000-image set",
    ".venv/bin/python -m pipeline.merge out/dataset out/shards/*": "it merges the SLURM tasks' shards",
}

# {command: the bug it hits}: run for real like the rest; its failure is reported, not counted,
# and once it passes the test fails until its entry goes (a bug found here, owned elsewhere).
KNOWN_BROKEN: dict = {}

_FENCE = re.compile(r"^```(\w*)\s*$")
_ASSIGNMENT = re.compile(r"^[A-Za-z_]\w*=\S*$")

# Runs a Python command until its argument parser has parsed the command line, then stops it:
# the parse-check of a command that is not run. argv[1:] is a JSON list of ["-m" or "script",
# target, args...]; one line of JSON per check comes back.
_PARSE_ONLY = textwrap.dedent("""
    import argparse, json, os, runpy, sys
    class Parsed(BaseException):
        pass
    depth = [0]
    def stop_after(original):
        def parse(self, args=None, namespace=None):
            depth[0] += 1
            try:
                result = original(self, args, namespace)
            finally:
                depth[0] -= 1
            if depth[0] == 0:  # the command's own call, not parse_args' inner one
                raise Parsed
            return result
        return parse
    for name in ("parse_args", "parse_known_args"):
        setattr(argparse.ArgumentParser, name, stop_after(getattr(argparse.ArgumentParser, name)))
    for kind, target, *args in json.loads(sys.argv[1]):
        sys.argv, path = [target, *args], list(sys.path)
        try:
            if kind == "-m":
                runpy.run_module(target, run_name="__main__", alter_sys=True)
            else:
                sys.path.insert(0, os.path.dirname(os.path.abspath(target)))
                runpy.run_path(target, run_name="__main__")
            outcome = "it ended without parsing arguments"
        except Parsed:
            outcome = "parsed"
        except SystemExit as exc:
            outcome = f"it exited {exc.code} while parsing its arguments"
        except Exception as exc:  # a parser whose usage errors are exceptions (pipeline.core.base.runner)
            outcome = f"it refused its arguments: {type(exc).__name__}: {exc}"
        sys.path[:] = path
        print(json.dumps([target, outcome]), flush=True)
""")


def page_commands(path: str) -> list[tuple[str, str]]:
    """(prelude, command) per command line of the page's ```bash / ```sh blocks, in order; the
    prelude holds the block's ``NAME=value`` lines before it."""
    with open(path, encoding="utf-8") as fh:
        lines = fh.read().splitlines()
    out, block = [], None
    for line in lines:
        fence = _FENCE.match(line.strip())
        if block is None:
            if fence and fence.group(1) in ("bash", "sh"):
                block, pending, prelude = [], "", []
            continue
        if line.strip() == "```":
            block = None
            continue
        if line.rstrip().endswith("\\"):
            pending += line.rstrip()[:-1] + " "
            continue
        command, pending = (pending + line).strip(), ""
        if not command or command.startswith("#"):
            continue
        if _ASSIGNMENT.match(command):
            prelude.append(command)
            continue
        out.append(("\n".join(prelude), command))
    return out


def normalised(command: str) -> str:
    return " ".join(shlex.split(command, comments=True))


@pytest.fixture(scope="module")
def fresh_copy(tmp_path_factory, real_blender):
    """The working tree's files in a new folder, with this checkout's installed .venv, and a
    ``blender`` on PATH that is the real Blender program."""
    venv = os.path.realpath(os.path.join(ROOT, ".venv"))
    stamp = os.path.join(venv, ".installed")
    if not os.path.exists(stamp):
        pytest.skip(f"{venv} is not set up by make setup ({stamp} missing); run make setup first")
    copy = tmp_path_factory.mktemp("fresh") / "amodal-studio"
    files = subprocess.run(["git", "ls-files", "-z", "--cached", "--others", "--exclude-standard"], cwd=ROOT,
                           capture_output=True, check=True).stdout.decode().split("\0")
    for rel in filter(None, files):
        src = os.path.join(ROOT, rel)
        if os.path.isfile(src) and not os.path.islink(src):
            os.makedirs(os.path.dirname(copy / rel), exist_ok=True)
            shutil.copy2(src, copy / rel)
    os.symlink(venv, copy / ".venv")
    # As after make setup: what the venv's stamp depends on is older than the stamp, so make
    # does not reinstall into this checkout's environment (which the copy's .venv links to).
    with open(copy / "Makefile", encoding="utf-8") as fh:
        rule = re.search(r"^\$\(VENV\)/\.installed:(.*)$", fh.read(), re.M)
    old = os.stat(stamp).st_mtime - 60
    for name in rule.group(1).split() if rule else ():
        if (copy / name).exists():
            os.utime(copy / name, (old, old))
    if subprocess.run(["make", "-q", ".venv/.installed"], cwd=copy, capture_output=True).returncode != 0:
        pytest.fail("make would set up the copy's .venv again, which is this checkout's: the Makefile's stamp rule "
                    "changed; teach fresh_copy its prerequisites", pytrace=False)
    bindir = tmp_path_factory.mktemp("bin")
    wrapper = bindir / "blender"
    wrapper.write_text(f"#!/bin/sh\nexec {shlex.quote(real_blender[0])} \"$@\"\n")
    wrapper.chmod(wrapper.stat().st_mode | stat.S_IXUSR | stat.S_IXGRP | stat.S_IXOTH)
    env = dict(os.environ, VIRTUAL_ENV=str(copy / ".venv"),
               PATH=os.pathsep.join([str(copy / ".venv" / "bin"), str(bindir), os.environ.get("PATH", "")]))
    env.pop("PYTHONPATH", None)
    return copy, env


def expanded(copy, env, prelude: str, command: str) -> list[str]:
    """The command's words as bash expands them (variables, globs), without running it."""
    script = f"{prelude}\nset -- {command}\nprintf '%s\\0' \"$@\""
    out = subprocess.run(["bash", "-c", script], cwd=copy, env=env, capture_output=True, check=True).stdout
    return out.decode().split("\0")[:-1]


def python_target(argv: list[str]) -> list[str] | None:
    """["-m", module, args...] or ["script", path, args...] of a Python command, or None."""
    if os.path.basename(argv[0]).startswith("python") and len(argv) > 1:
        return ["-m", argv[2], *argv[3:]] if argv[1] == "-m" else ["script", argv[1], *argv[2:]]
    return None


def parse_checks(copy, env, argv: list[str]) -> tuple[list, list[str]]:
    """(Python parse-checks to run, problems found here) for a command that is not run."""
    while len(argv) > 1 and re.fullmatch(r"[A-Za-z_][A-Za-z0-9_]*=.*", argv[0]):
        argv = argv[1:]  # NAME=value before a command sets its environment: check the command
    if argv[0] == "torchrun":
        return [["-m", *argv[argv.index("-m") + 1:]]], []
    if argv[0] == "blender" and "--python" in argv:  # the same script, run by the bpy module
        i = argv.index("--python")
        rest = argv[argv.index("--") + 1:] if "--" in argv else []
        return [["script", argv[i + 1], *rest]], []
    if argv[0] == "blender" and "--command" in argv:
        i = argv.index("--command")
        proc = subprocess.run([*argv[:i + 3], "--help"], cwd=copy, env=env, capture_output=True, text=True,
                              timeout=300)
        return [], [] if proc.returncode == 0 else [f"{shlex.join(argv[:i + 3])} --help: exit {proc.returncode}"]
    if argv[0] == "pip":
        proc = subprocess.run([*argv[:2], "--dry-run", *argv[2:]], cwd=copy, env=env, capture_output=True,
                              text=True, timeout=300)
        return [], [] if proc.returncode == 0 else [f"pip --dry-run: {proc.stderr[-500:]}"]
    if argv[0] == "bash" and len(argv) > 1:  # a shell script: its syntax
        proc = subprocess.run(["bash", "-n", argv[1]], cwd=copy, env=env, capture_output=True, text=True, timeout=60)
        return [], [] if proc.returncode == 0 else [f"bash -n {argv[1]}: {proc.stderr[-500:]}"]
    if argv[0] == "make":
        proc = subprocess.run(["make", "-n", *argv[1:]], cwd=copy, env=env, capture_output=True, text=True,
                              timeout=60)
        if proc.returncode != 0:
            return [], [f"make -n: {proc.stderr[-500:]}"]
        checks = []
        for line in proc.stdout.splitlines():
            words = shlex.split(line)
            target = python_target(words) if words else None
            if target and target[:2] != ["-m", "pytest"]:
                checks.append(target)
        return checks, []
    target = python_target(argv)
    if argv[0] == "pytest" or target and target[:2] == ["-m", "pytest"]:
        args = argv[1:] if argv[0] == "pytest" else argv[3:]
        proc = subprocess.run([sys.executable, "-m", "pytest", "--collect-only", "-q", *args], cwd=copy, env=env,
                              capture_output=True, text=True, timeout=300)
        return [], [] if proc.returncode == 0 else [f"pytest --collect-only: {proc.stdout[-800:]}"]
    if target:
        return [target], []
    return [], ["no parse-check for this kind of command"]


def run_page(page: str, copy, env) -> None:
    path = copy / page
    assert path.exists(), f"{page} is missing"
    ran, checked, failures, checks = [], [], [], []
    for prelude, command in page_commands(path):
        key = normalised(command)
        if key in NOT_RUN:
            argv = expanded(copy, env, prelude, command)
            todo, problems = parse_checks(copy, env, argv)
            checks += [(command, t) for t in todo]
            failures += [f"{page}: `{command}` (not run: {NOT_RUN[key]}): {p}" for p in problems]
            checked.append(command)
            continue
        start = time.monotonic()
        try:
            proc = subprocess.run(["bash", "-c", f"{prelude}\n{command}"], cwd=copy, env=env, capture_output=True,
                                  text=True, timeout=SHORT_S)
        except subprocess.TimeoutExpired:
            failures.append(f"{page}: `{command}` ran over {SHORT_S} s: shorten it, or list it in NOT_RUN with why")
            continue
        took = time.monotonic() - start
        if key in KNOWN_BROKEN:
            if proc.returncode == 0:
                failures.append(f"{page}: `{command}` passes now: drop it from KNOWN_BROKEN")
            else:
                print(f"\nKNOWN BROKEN {page}: `{command}` exited {proc.returncode}: {KNOWN_BROKEN[key]}")
            continue
        if proc.returncode != 0:
            failures.append(f"{page}: `{command}` exited {proc.returncode} after {took:.0f} s:\n"
                            f"{proc.stdout[-1500:]}\n{proc.stderr[-1500:]}")
        ran.append(f"{took:6.1f} s  {command}")
    if checks:
        proc = subprocess.run([sys.executable, "-c", _PARSE_ONLY, json.dumps([t for _, t in checks])], cwd=copy,
                              env=env, capture_output=True, text=True, timeout=600)
        results = [json.loads(line) for line in proc.stdout.splitlines() if line.startswith("[")]
        for (command, target), result in zip(checks, results + [None] * len(checks)):
            if result is None or result[1] != "parsed":
                why = result[1] if result else f"the parse-check stopped: {proc.stderr[-1500:]}"
                failures.append(f"{page}: `{command}` (not run: {NOT_RUN[normalised(command)]}): "
                                f"{shlex.join(target[1:])}: {why}")
    print(f"\n{page}: ran {len(ran)}, parse-checked {len(checked)} (not run)")
    print("\n".join(ran))
    assert not failures, "\n\n".join(failures)


def test_every_not_run_entry_is_a_documented_command():
    documented = {normalised(c) for page in PAGES for _, c in page_commands(os.path.join(ROOT, page))}
    stale = sorted((set(NOT_RUN) | set(KNOWN_BROKEN)) - documented)
    assert not stale, f"NOT_RUN or KNOWN_BROKEN list commands no page has any more: {stale}"


@pytest.mark.slow
@pytest.mark.blender
@pytest.mark.real_blender
@pytest.mark.parametrize("page", PAGES)
def test_page_commands_run_as_written(page, fresh_copy):
    copy, env = fresh_copy
    run_page(page, copy, env)


def test_the_parse_check_passes_good_arguments_and_fails_a_flag_the_command_lacks():
    checks = [["-m", "pipeline.check", "out/quick", "--no-pictures"], ["-m", "pipeline.check", "out/quick", "--nope"],
              ["script", "pipeline/render.py", "--preset", "presets/quick.toml", "--out", "out/x", "--num", "two"]]
    proc = subprocess.run([sys.executable, "-c", _PARSE_ONLY, json.dumps(checks)], cwd=ROOT, capture_output=True,
                          text=True, timeout=120)
    outcomes = [json.loads(line)[1] for line in proc.stdout.splitlines() if line.startswith("[")]
    assert outcomes == ["parsed", "it exited 2 while parsing its arguments",
                        "it exited 2 while parsing its arguments"], proc.stdout + proc.stderr
    assert not os.path.exists(os.path.join(ROOT, "out", "x"))


def test_scripts_run_by_python_import_the_installed_project_without_editing_sys_path():
    """The project installs itself (make setup: pip install -e .); only entry points a Blender program
    runs (pipeline/render.py, the add-on's loaders) put the checkout on sys.path, and gpu_check.sh
    does it for a GPU machine's bare Python."""
    import glob

    scripts = glob.glob(os.path.join(ROOT, "benchmarks", "*.py")) + glob.glob(os.path.join(ROOT, "docs", "scripts", "*.py"))
    editing = [os.path.relpath(p, ROOT) for p in scripts
               if re.search(r"sys\.path\.(insert|append)", open(p, encoding="utf-8").read())]
    assert scripts and editing == []


@pytest.mark.slow
def test_the_makefiles_install_step_keeps_setuptools_editable_banner_out(tmp_path):
    """make setup's `pip install -e .` line, run as written into a throwaway venv (this venv's pip
    and setuptools copied in, nothing downloaded): setuptools' boxed "Editable installation."
    notice, which pip 26 passes on even under -q, does not show."""
    import glob
    import sysconfig

    with open(os.path.join(ROOT, "Makefile"), encoding="utf-8") as fh:
        (line,) = [ln.strip() for ln in fh if "-e ." in ln and "pip install" in ln]
    venv, project = tmp_path / "venv", tmp_path / "project"
    subprocess.run([sys.executable, "-m", "venv", "--without-pip", str(venv)], check=True, timeout=120)
    site = next((venv / "lib").glob("python3*/site-packages"))
    # This venv's site-packages. Not through `import pip` (nor a find_spec of it): setuptools'
    # distutils hack then switches this process to the stdlib's distutils for good, and a later
    # import of setuptools (torch.compile's C++ builder) fails its own assertion.
    ours = sysconfig.get_paths()["purelib"]
    for name in ("pip", "setuptools", "_distutils_hack"):
        shutil.copytree(os.path.join(ours, name), site / name, ignore=shutil.ignore_patterns("__pycache__"))
        for info in glob.glob(os.path.join(ours, f"{name}-*.dist-info")):
            shutil.copytree(info, site / os.path.basename(info))
    project.mkdir()
    for name in ("pyproject.toml", "requirements.txt", "requirements-farm.txt", "README.md"):
        shutil.copy(os.path.join(ROOT, name), project / name)
    for package in ("pipeline", "train", "blender_addon"):
        shutil.copytree(os.path.join(ROOT, package), project / package,
                        ignore=shutil.ignore_patterns("__pycache__"))
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "PYTHONWARNINGS", "VIRTUAL_ENV")}

    def install(command):
        proc = subprocess.run(["bash", "-c", command.replace("$(BIN)", str(venv / "bin"))], cwd=project, env=env,
                              capture_output=True, text=True, timeout=600)
        assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-2000:]
        return proc.stdout + proc.stderr

    shown = install(line.replace('PYTHONWARNINGS="ignore:Editable installation" ', ""))
    if "Editable installation" not in shown:
        pytest.skip("this pip and setuptools print no editable-install notice to drop")
    subprocess.run([str(venv / "bin" / "python"), "-m", "pip", "uninstall", "-q", "-y", "amodal-studio"], check=True,
                   env=env, timeout=120)
    assert install(line) == ""
