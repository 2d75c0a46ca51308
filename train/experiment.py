"""Render a dataset, train ViTA-Seg on it and score it on held-out object models: one command.

    python -m train.experiment --preset presets/experiment_cpu.toml \\
        --train-config train/configs/experiment_cpu.toml --out runs/exp_cpu
    python -m train.experiment --preset presets/vita_simdata.toml \\
        --train-config train/configs/experiment_gpu.toml --out runs/exp_gpu

Stages, each resumable (rerun the same command after a kill and it continues where it
stopped): ``render`` (pipeline/render.py into OUT/dataset, resuming its finished images),
``train`` (python -m train.fit --resume auto into OUT/train), ``evaluate`` (python -m
train.evaluate on the val split, whose object models the train split never has) and
``report`` (OUT/report: the paper's table beside "amodal = visible" and the paper's own
ViTA-SimData rows, training curves, a contact sheet of val predictions, the resolved configs,
the commands to rerun each step, wall and CPU time per stage). OUT/experiment.json records
the inputs' contents: a rerun with a changed preset once the render has begun, or a changed
train config once a checkpoint exists, is refused.

RGB-D: ``--depth-inputs none,ideal,sensor`` trains and scores one model per depth input on the
same held-out split (OUT/train, OUT/train_ideal, OUT/train_sensor...), and the report adds
``depth_table.md``: RGB, RGB + ideal depth, RGB + sensor depth side by side. Each
``--sensor-profile NAME`` (a [depth_sensor] profile, e.g. azure_kinect_nfov_unbinned) renders
the preset with that sensor (the first into OUT/dataset, the others into OUT/datasets/NAME, same
seed, so the same scenes) and adds one sensor row per profile.

Exit status: 0 done, 2 bad input (named), 1 a stage failed (rerun to resume).
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import shlex
import signal
import subprocess
import sys
import threading
import time
from dataclasses import dataclass
from pathlib import Path

from pipeline.core.base.fileio import atomic_write, read_json, write_json
from pipeline.core.base.runner import ArgumentParser, Failed, check_output_folder, command

from .config import ConfigError, config_to_dict, dump_toml, load_config
from .data import resolve_split
from .errors import InputError, MissingInput
from .fingerprint import changes, file_entry, records_digest, refusal
from .report import write_report

ROOT = Path(__file__).resolve().parents[1]
STAGES = ("render", "train", "evaluate", "report")
STATE = "experiment.json"
# What an experiment writes in OUT: none of it may be one of its inputs.
OUT_PARTS = (STATE, "train_config.toml", "dataset", "datasets", "shards", "train", "report", "logs")
STAGE_INPUTS = {
    "render": ("preset", "render_set", "dataset", "render_jobs", "sensor_profiles"),
    "train": ("train_config", "set_train"),
}
DEPTH_LABELS = {"none": "RGB", "ideal": "RGB + ideal depth", "sensor": "RGB + sensor depth"}


@dataclass(frozen=True)
class Variant:
    """One model of the experiment: the depth it takes, the dataset it trains on, its folders.

    The first variant keeps the folders a single-model experiment has always had (OUT/train,
    OUT/report/eval.json, stages ``train`` / ``evaluate``); the others are suffixed with ``name``.
    """

    name: str  # "rgb", "ideal", "sensor" or "sensor-<profile>"
    depth: str  # none | ideal | sensor (train.data.depth)
    dataset: Path
    train_dir: Path
    eval_file: Path
    suffix: str  # "" for the first variant, " <name>" for the others (stage and log names)
    profile: str = ""  # the --sensor-profile its dataset was rendered with, if any

    @property
    def label(self) -> str:
        return DEPTH_LABELS[self.depth] + (f" ({self.profile})" if self.profile else "")


def _profile_sets(profile: str, base_dir: Path) -> list[str]:
    """The preset overrides that render with sensor ``profile`` (its kind from the profile itself).

    Raises:
        InputError: naming ``--sensor-profile`` when the profile is unknown or the renderer has no
            depth-sensor models.
    """
    try:
        from pipeline.core.config.depth_profiles import load_profile
    except ImportError:
        raise InputError(f"--sensor-profile {profile}: this renderer has no depth-sensor models "
                         f"(pipeline/core/config/depth_profiles.py)") from None
    try:
        kind = load_profile(profile, str(base_dir)).kind
    except ValueError as exc:  # ConfigError naming depth_sensor.profile
        raise InputError(f"--sensor-profile {profile}: {exc}") from None
    return [f'depth_sensor.kind="{kind}"', f'depth_sensor.profile="{profile}"']

class StageFailed(Failed):
    """A stage's command exited non-zero for a reason other than bad input."""


def _children_cpu() -> float:
    r = resource.getrusage(resource.RUSAGE_CHILDREN)
    return r.ru_utime + r.ru_stime


def _self_cpu() -> float:
    r = resource.getrusage(resource.RUSAGE_SELF)
    return r.ru_utime + r.ru_stime


def _upgrade_inputs(old: dict) -> dict:
    """The inputs of a folder an older version wrote (paths and ``*_sha256`` side by side) as today's entries."""
    old = dict(old)
    old.setdefault("render_jobs", 1 if old.get("preset") and not old.get("dataset") else None)
    old.setdefault("sensor_profiles", [])
    old.setdefault("depth_inputs", ["none"])
    for key in ("preset", "train_config"):
        if f"{key}_sha256" in old:
            digest = old.pop(f"{key}_sha256")
            old[key] = {"path": old[key], "sha256": digest} if old.get(key) else None
    if isinstance(old.get("dataset"), str):
        old["dataset"] = {"path": old["dataset"]}  # compared by path: the content was not recorded
    return old


class Experiment:
    """One experiment folder: its inputs, stage state and timings (``experiment.json``)."""

    def __init__(self, args: argparse.Namespace):
        for flag, value in (("--preset", args.preset), ("--dataset", args.dataset), ("--train-config", args.train_config),
                            ("--out", args.out)):
            if value == "":
                raise InputError(f"{flag}: empty path")
        self.out = Path(args.out)
        self.preset = Path(args.preset) if args.preset else None
        self.train_config = Path(args.train_config)
        self.render_set, self.train_set = list(args.render_set), list(args.set_train)
        self.render_jobs = args.render_jobs
        self.external = Path(args.dataset) if args.dataset else None
        self.force = args.force
        self.python = sys.executable
        self.dataset = self.external or self.out / "dataset"
        self.train_dir = self.out / "train"
        self.report_dir = self.out / "report"
        self.depth_inputs = [d.strip() for d in args.depth_inputs.split(",") if d.strip()]
        self.sensor_profiles = list(args.sensor_profile)
        self.variants = self._variants()
        self._check_inputs()
        self.state = self._load_state()

    def _variants(self) -> list[Variant]:
        """The models to train: one per depth input, one sensor model per sensor profile."""
        bad = [d for d in self.depth_inputs if d not in DEPTH_LABELS]
        if bad or not self.depth_inputs or len(set(self.depth_inputs)) != len(self.depth_inputs):
            raise InputError(f"--depth-inputs {','.join(self.depth_inputs)}: expected distinct names of "
                             f"{', '.join(DEPTH_LABELS)} (comma-separated)")
        if self.sensor_profiles and self.external:
            raise InputError(f"--sensor-profile {self.sensor_profiles[0]}: renders the preset with that sensor; "
                             f"with --dataset the export's own sensor depth (depth_sensor_file) is used")
        if len(set(self.sensor_profiles)) != len(self.sensor_profiles):
            raise InputError(f"--sensor-profile: each profile once, got {', '.join(self.sensor_profiles)}")
        if self.sensor_profiles and "sensor" not in self.depth_inputs:
            raise InputError("--sensor-profile: needs 'sensor' in --depth-inputs (a sensor model per profile)")
        wanted = []
        for depth in self.depth_inputs:
            if depth == "sensor" and self.sensor_profiles:
                wanted += [("sensor" if len(self.sensor_profiles) == 1 else f"sensor-{p}", depth, p)
                           for p in self.sensor_profiles]
            else:
                wanted.append(({"none": "rgb"}.get(depth, depth), depth, ""))
        out = []
        for n, (name, depth, profile) in enumerate(wanted):
            first = n == 0
            out.append(Variant(
                name=name, depth=depth, dataset=self.profile_dataset(profile),
                train_dir=self.train_dir if first else self.out / f"train_{name}",
                eval_file=self.report_dir / ("eval.json" if first else f"eval_{name}.json"),
                suffix="" if first else f" {name}", profile=profile))
        return out

    def profile_dataset(self, profile: str) -> Path:
        """The dataset rendered with sensor ``profile`` (the first profile's, or no profile's, is OUT/dataset)."""
        if not profile or not self.sensor_profiles or profile == self.sensor_profiles[0]:
            return self.dataset
        return self.out / "datasets" / profile

    def renders(self) -> list[tuple[Path, list[str], str]]:
        """(dataset folder, preset overrides, name) of each dataset to render."""
        if self.external:
            return []
        base = self.preset.parent
        if not self.sensor_profiles:
            return [(self.dataset, list(self.render_set), "")]
        return [(self.profile_dataset(p), [*self.render_set, *_profile_sets(p, base)], "" if k == 0 else p)
                for k, p in enumerate(self.sensor_profiles)]

    # ---------------------------------------------------------------- inputs and state
    def _check_inputs(self) -> None:
        if self.render_jobs < 1:
            raise InputError(f"--render-jobs: expected at least 1, got {self.render_jobs}")
        if self.external is None and self.preset is None:
            raise InputError("give --preset (to render a dataset) or --dataset DIR (an existing export)")
        if self.external is not None and self.preset is not None:
            raise InputError(f"--dataset {self.external} and --preset {self.preset}: give one; --preset renders a "
                             f"dataset into OUT/dataset, --dataset uses an existing export instead")
        check_output_folder(self.out, "--out", inputs=[("--preset", self.preset), ("--train-config", self.train_config),
                                                       ("--dataset", self.external)],
                            writes=OUT_PARTS + tuple(part for v in self.variants if v.suffix for part in
                                                     (v.train_dir.name, self.train_config_file(v).name)),
                            force=self.force)
        if self.preset is not None and not self.preset.is_file():
            raise MissingInput(f"preset not found: {self.preset}")
        if not self.train_config.is_file():
            raise MissingInput(f"train config not found: {self.train_config}")
        if self.external is not None:
            for split in ("train", "val"):
                if not (self.external / "annotations" / f"{split}.json").is_file():
                    raise MissingInput(f"--dataset {self.external}: no annotations/{split}.json")
            if "sensor" in self.depth_inputs:
                try:
                    images = read_json(str(self.external / "annotations" / "val.json")).get("images")
                except (ValueError, AttributeError) as exc:
                    raise InputError(f"--dataset {self.external}: annotations/val.json is not a COCO file ({exc})") from None
                if not images or not isinstance(images[0], dict) or "depth_sensor_file" not in images[0]:
                    raise InputError(f"--depth-inputs sensor: --dataset {self.external} has no sensor depth (its images "
                                     f"name no depth_sensor_file; render it with a [depth_sensor] kind)")
        for _, sets, _ in self.renders():  # a bad --render-set or --sensor-profile is refused here, before any stage
            kind = self._sensor_kind(sets)
            if "sensor" in self.depth_inputs and not self.sensor_profiles and kind in ("ideal", None):
                raise InputError(f"--depth-inputs sensor: the preset {self.preset} renders no sensor depth "
                                 f"(depth_sensor.kind is {kind!r}); give --sensor-profile NAME, or set [depth_sensor] "
                                 f"kind in the preset (or --render-set depth_sensor.kind=...)")
        # Validate the train config now (with what the experiment sets), before any stage runs.
        self.resolved = {v.name: load_config(self.train_config, self._train_overrides(v)) for v in self.variants}
        self.resolved_train = self.resolved[self.variants[0].name]

    def _sensor_kind(self, sets: list[str]) -> str | None:
        """The [depth_sensor] kind the preset renders with ``sets`` applied (None: a renderer without one)."""
        from pipeline.core.config.config import apply_overrides, config_from_dict, config_to_dict, load_preset

        cfg = load_preset(str(self.preset))
        cfg = config_from_dict(apply_overrides(config_to_dict(cfg), sets), "--render-set",
                               base_dir=str(self.preset.resolve().parent))
        return getattr(getattr(cfg, "depth_sensor", None), "kind", None)

    def _train_overrides(self, v: Variant) -> list[str]:
        return [f'data.root="{v.dataset}"', f'train.out_dir="{v.train_dir}"', *self.train_set,
                *([f'data.depth="{v.depth}"'] if v.depth != "none" else [])]

    def train_config_file(self, v: Variant) -> Path:
        return self.out / ("train_config.toml" if not v.suffix else f"train_config_{v.name}.toml")

    def _inputs(self) -> dict:
        """What the folder is made of, files by content (``train.fingerprint``, as ``train.fit``'s runs)."""
        dataset = None
        if self.external:
            dataset = {"path": str(self.external)}
            for split in ("train", "val"):
                ann, root = resolve_split(self.external, split)
                dataset[split] = records_digest(ann, root)
        return {
            "preset": file_entry(str(self.preset)) if self.preset else None,
            "render_set": self.render_set if not self.external else [],
            "render_jobs": self.render_jobs if not self.external else None,
            "dataset": dataset,
            "train_config": file_entry(str(self.train_config)),
            "set_train": self.train_set,
            "sensor_profiles": self.sensor_profiles,
            "depth_inputs": self.depth_inputs,
        }

    def _load_state(self) -> dict:
        path = self.out / STATE
        inputs = self._inputs()
        if not path.is_file():
            if self.out.exists() and any(self.out.iterdir()):
                raise InputError(f"{self.out} exists and is not an experiment folder (no {STATE}); choose a new --out")
            return {"inputs": inputs, "stages": {}, "created": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())}
        try:
            state = json.loads(path.read_text())
            old = state["inputs"]
        except (json.JSONDecodeError, KeyError, TypeError) as e:
            raise InputError(f"{path}: unreadable experiment state ({e}); choose a new --out") from None
        # An input is fixed once something was made from it: the preset once the render has
        # begun, the train config once a checkpoint exists. Until then it may still change,
        # e.g. the train config while the dataset renders.
        fixed = set()
        if state.get("stages", {}).get("render", {}).get("runs", 0) > 0 or (self.out / "dataset").exists():
            fixed |= set(STAGE_INPUTS["render"])
        if any((v.train_dir / "last.pt").exists() for v in self.variants):
            fixed |= set(STAGE_INPUTS["render"]) | set(STAGE_INPUTS["train"])
        old = _upgrade_inputs(old)
        changed = changes(old, inputs, [k for k in inputs if k in fixed])
        if changed:
            raise refusal(str(self.out), old, inputs, changed,
                          "rerun with the original inputs to resume, or choose a new --out")
        state["inputs"] = inputs
        return state

    def _save(self) -> None:
        self.state["updated"] = time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())
        write_json(str(self.out / STATE), self.state)

    def stage(self, name: str) -> dict:
        return self.state["stages"].setdefault(name, {"done": False, "wall_s": 0.0, "cpu_s": 0.0, "runs": 0})

    # ---------------------------------------------------------------- commands
    def commands(self) -> dict[str, list[str]]:
        """The command line of each stage, as the report's commands.sh lists them."""
        cmds = {}
        for dataset, overrides, name in self.renders():
            render = [self.python, str(ROOT / "pipeline" / "render.py"), "--preset", str(self.preset)]
            sets = [x for s in overrides for x in ("--set", s)]
            n, tag = self.render_jobs, f" {name}" if name else ""
            if n == 1:
                cmds[f"render{tag}"] = render + ["--out", str(dataset)] + sets
            else:
                for k in range(1, n + 1):
                    cmds[f"render{tag} {k}/{n}"] = render + ["--out", str(self.shard_dir(k, name)), "--shard",
                                                             f"{k}/{n}"] + sets
                cmds[f"merge{tag}"] = [self.python, "-m", "pipeline.merge", str(dataset),
                                       *(str(self.shard_dir(k, name)) for k in range(1, n + 1))]
        for v in self.variants:
            cmds[f"train{v.suffix}"] = [self.python, "-m", "train.fit", "--config", str(self.train_config_file(v)),
                                        "--resume", "auto"]
        for v in self.variants:
            cmds[f"evaluate{v.suffix}"] = [self.python, "-m", "train.evaluate", "--checkpoint", str(v.train_dir / "last.pt"),
                                           "--data", str(v.dataset), "--split", "val", "--out", str(v.eval_file)]
        return cmds

    def shard_dir(self, k: int, name: str = "") -> Path:
        return self.out / "shards" / (f"{name}_{k}" if name else str(k))

    def _run(self, name: str, cmd: list[str], log_name: str) -> None:
        """Run one stage's command, teeing its output to OUT/logs/<stage>.log; time it."""
        self._run_many(name, [(cmd, log_name, "")])

    def _run_many(self, name: str, jobs: list[tuple[list[str], str, str]]) -> None:
        """Run commands side by side (``(cmd, log_name, prefix)`` each), teeing each one's
        output to OUT/logs/<log_name> and to stdout (lines prefixed), and time them as one
        stage. A non-zero exit of any command fails the stage once all have ended; an
        interrupt stops them all."""
        st = self.stage(name)
        st["runs"] += 1
        self._save()
        (self.out / "logs").mkdir(parents=True, exist_ok=True)
        env = {**os.environ, "PYTHONPATH": os.pathsep.join(filter(None, [str(ROOT), os.environ.get("PYTHONPATH")]))}
        if name != "render" and self.resolved_train.train.threads > 0:  # train.evaluate follows train.threads
            env["OMP_NUM_THREADS"] = str(self.resolved_train.train.threads)
        t0, c0 = time.time(), _children_cpu()
        procs, pumps, logs = [], [], []
        out_lock = threading.Lock()

        def pump(proc, log, prefix):
            for line in proc.stdout:
                with out_lock:
                    sys.stdout.write(prefix + line)
                    sys.stdout.flush()
                log.write(line)
                log.flush()

        try:
            for cmd, log_name, prefix in jobs:
                print(f"[{name}] {shlex.join(cmd)}", flush=True)
                log = open(self.out / "logs" / log_name, "a")
                logs.append(log)
                log.write(f"\n$ {shlex.join(cmd)}\n")
                proc = subprocess.Popen(cmd, cwd=ROOT, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
                procs.append(proc)
                pumps.append(threading.Thread(target=pump, args=(proc, log, prefix), daemon=True))
                pumps[-1].start()
            codes = [proc.wait() for proc in procs]
            for t in pumps:
                t.join()
        except BaseException:
            for proc in procs:
                proc.terminate()
            for proc in procs:
                proc.wait()
            raise
        finally:
            for log in logs:
                log.close()
            st["wall_s"] = round(st["wall_s"] + time.time() - t0, 1)
            st["cpu_s"] = round(st["cpu_s"] + _children_cpu() - c0, 1)
            self._save()
        failed = [(rc, self.out / "logs" / log_name) for (_, log_name, _), rc in zip(jobs, codes) if rc != 0]
        for rc, log_path in failed:  # a refused input is named first: rerunning cannot fix it
            if rc == 2:
                raise InputError(f"stage {name} refused its input (see {log_path})")
        if failed:
            rc, log_path = failed[0]
            raise StageFailed(f"stage {name} failed with exit status {rc} (see {log_path}); rerun the same command to resume")

    # ---------------------------------------------------------------- stages
    def run(self, stages: tuple[str, ...]) -> None:
        self.out.mkdir(parents=True, exist_ok=True)
        self._save()
        for kind in stages:
            for name, arg in ([(f"{kind}{v.suffix}", v) for v in self.variants] if kind in ("train", "evaluate")
                              else [(kind, None)]):
                st = self.stage(name)
                if st["done"] and name != "report":
                    print(f"[{name}] done already ({st['wall_s']:.0f} s wall, {st['cpu_s']:.0f} CPU s); skipping",
                          flush=True)
                    continue
                getattr(self, f"_stage_{kind}")(*([arg] if arg is not None else []))
                st["done"] = True
                self._save()
        print(f"experiment finished: report in {self.report_dir}", flush=True)

    def _stage_render(self) -> None:
        if self.external:
            print(f"[render] using the existing export {self.external}", flush=True)
            return
        cmds = self.commands()
        n = self.render_jobs
        for _, _, name in self.renders():
            tag, log = (f" {name}", f"_{name}") if name else ("", "")
            if n == 1:
                self._run("render", cmds[f"render{tag}"], f"render{log}.log")
                continue
            # Shards render side by side into OUT/shards/K (each resumes its own images), then
            # merge into OUT/dataset: the physics of one renderer keeps about one core busy.
            self._run_many("render", [(cmds[f"render{tag} {k}/{n}"], f"render{log}_{k}.log", f"[{k}/{n}] ")
                                      for k in range(1, n + 1)])
            self._run("render", cmds[f"merge{tag}"], f"merge{log}.log")

    def _stage_train(self, v: Variant) -> None:
        atomic_write(str(self.train_config_file(v)), (
            f"# Resolved by train.experiment from {self.train_config} (+ data.root, train.out_dir"
            f"{', data.depth' if v.depth != 'none' else ''}{', ' + ', '.join(self.train_set) if self.train_set else ''})\n"
            + dump_toml(config_to_dict(self.resolved[v.name]))).encode())
        self._run(f"train{v.suffix}", self.commands()[f"train{v.suffix}"], f"train{v.suffix.replace(' ', '_')}.log")

    def _stage_evaluate(self, v: Variant) -> None:
        self.report_dir.mkdir(parents=True, exist_ok=True)
        self._run(f"evaluate{v.suffix}", self.commands()[f"evaluate{v.suffix}"],
                  f"evaluate{v.suffix.replace(' ', '_')}.log")

    def _stage_report(self) -> None:
        t0, c0 = time.time(), _self_cpu()
        st = self.stage("report")
        st["runs"] += 1
        write_report(self)
        st["wall_s"] = round(st["wall_s"] + time.time() - t0, 1)
        st["cpu_s"] = round(st["cpu_s"] + _self_cpu() - c0, 1)
        self._save()
        write_report(self, timings_only=True)  # the timings table includes the report stage itself


def parse_args(argv=None) -> argparse.Namespace:
    p = ArgumentParser(prog="python -m train.experiment", description=__doc__.split("\n\n")[0],
                                formatter_class=argparse.RawDescriptionHelpFormatter, epilog=__doc__.split("\n\n", 1)[1])
    p.add_argument("--preset", help="pipeline preset to render the dataset from (e.g. presets/experiment_cpu.toml)")
    p.add_argument("--dataset", help="use this existing export (annotations/train.json + val.json) instead of rendering")
    p.add_argument("--train-config", required=True, help="trainer TOML (e.g. train/configs/experiment_cpu.toml)")
    p.add_argument("--out", required=True, help="experiment folder to create or resume")
    p.add_argument("--render-set", action="append", default=[], metavar="SECTION.KEY=VALUE",
                   help="override a preset value for the render (pipeline/render.py --set); repeatable")
    p.add_argument("--render-jobs", type=int, default=1, metavar="N",
                   help="render N shards side by side, then merge them (default 1); each renderer's physics "
                        "keeps about one core busy, so use the number of cores")
    p.add_argument("--set-train", action="append", default=[], metavar="SECTION.KEY=VALUE",
                   help="override a train config value (train.fit --set); repeatable")
    p.add_argument("--force", action="store_true",
                   help="use --out even where the experiment would write over an input or into a dataset folder")
    p.add_argument("--depth-inputs", default="none", metavar="LIST",
                   help="one model per depth input, compared in report/depth_table.md: comma-separated of none (RGB), "
                        "ideal (the renderer's depth), sensor (the simulated sensor's); default none")
    p.add_argument("--sensor-profile", action="append", default=[], metavar="NAME",
                   help="render the preset with this [depth_sensor] profile and train a sensor-depth model on it "
                        "(needs sensor in --depth-inputs); repeatable, one dataset and one model per profile")
    p.add_argument("--stages", default=",".join(STAGES), help=f"comma-separated subset of {','.join(STAGES)} (in order)")
    return p.parse_args(argv)


def main(argv=None) -> int:
    a = parse_args(argv)
    stages = tuple(s.strip() for s in a.stages.split(",") if s.strip())
    bad = [s for s in stages if s not in STAGES]
    if bad:
        raise ConfigError(f"--stages: unknown stage(s) {', '.join(bad)}; choose from {', '.join(STAGES)}")
    exp = Experiment(a)

    def _terminate(signum, frame):  # a kill (SIGTERM) stops the stage's process too, as Ctrl-C does
        raise KeyboardInterrupt

    signal.signal(signal.SIGTERM, _terminate)
    exp.run(tuple(s for s in STAGES if s in stages))
    return 0


cli = command(main, what="the experiment", interrupted="rerun the same command to continue where it stopped")


if __name__ == "__main__":
    raise SystemExit(cli())
