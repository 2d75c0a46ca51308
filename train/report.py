"""The experiment's report folder: the paper's table, curves, a contact sheet, configs, commands.

Written by ``python -m train.experiment`` (its ``report`` stage) into OUT/report:

- ``README.md``: dataset, held-out check, the table, the CPU-tier bar, timings, throughput;
- ``table.md`` / ``table.txt``: mIoU_A / mIoU_V / mIoU_O and mIoU_O per occlusion bin for the
  model and "amodal = visible", beside the paper's ViTA-SimData rows;
- ``curves.png``: training loss and validation mIoU against the step;
- ``contact_sheet.png``: val instances with much of them hidden: RGB crop, visible input,
  predicted amodal, predicted occluded, ground truth;
- ``render_config.toml`` / ``train_config.toml``: the resolved configs;
- ``commands.sh``: the command of each stage, to rerun any one of them.

Every file is written atomically.
"""

from __future__ import annotations

import io
import json
import shlex
import statistics
from pathlib import Path

import numpy as np
from PIL import Image, ImageDraw

from pipeline.core.annotation.occlusion import PAPER_BIN_SHARES
from pipeline.core.base.fileio import atomic_write

from .data import load_annotations, resolve_split
from .evaluate import format_table
from .data.crop import crop_box
from .data.dataset import read_rgb
from .data.depth import image_depth_m, read_depth_m
from .logs import plot_curves, read_jsonl
from .metrics import BINS, iou, occlusion_rate
from .predictor import Predictor

# The paper's ViTA-SimData results (REFERENCE.md section 1): mIoU_A / mIoU_V / mIoU_O; the
# paper gives no per-bin numbers for ViTA-SimData (its occlusion-rate shares: PAPER_BIN_SHARES).
PAPER_ROWS = {
    "paper: ViTA-Seg dual head": (91.09, 91.48, 58.65),
    "paper: ViTA-Seg single head": (88.31, 91.01, 49.33),
    "paper: C2F-Seg": (85.17, 90.67, 53.28),
}

BIN_TITLES = {"non_occluded": "non-occ", "low": "low", "medium": "medium", "high": "high"}
CPU_TIER = {"delta_mIoU_A": 3.0, "mIoU_O": 30.0, "minutes_on_2_cores": 40.0}


def _f(v) -> str:
    return "-" if v is None else f"{v:.2f}"


def table_rows(eval_result: dict, model_name: str) -> list[tuple[str, dict]]:
    """(name, row) pairs: the model, "amodal = visible", then the paper's rows (no bins)."""
    results = eval_result["results"]
    model_key = next(k for k in results if k != "amodal = visible")
    rows = [(model_name, results[model_key]), ("amodal = visible", results["amodal = visible"])]
    for name, (a, v, o) in PAPER_ROWS.items():
        rows.append((name, {"mIoU_A": a, "mIoU_V": v, "mIoU_O": o, "bins": {b: {"mIoU_O": None} for b in BINS}}))
    return rows


def markdown_table(rows, shares: dict) -> str:
    head = "| model | mIoU_A | mIoU_V | mIoU_O | " + " | ".join(f"mIoU_O {BIN_TITLES[b]}" for b in BINS) + " |"
    lines = [head, "|" + "---|" * (4 + len(BINS))]
    for name, r in rows:
        lines.append(f"| {name} | {_f(r['mIoU_A'])} | {_f(r['mIoU_V'])} | {_f(r['mIoU_O'])} | "
                     + " | ".join(_f(r["bins"][b]["mIoU_O"]) for b in BINS) + " |")
    lines.append("| instances per bin, this val split (%) | | | | " + " | ".join(_f(shares.get(b)) for b in BINS) + " |")
    lines.append("| instances per bin, ViTA-SimData (%) | | | | - | "
                 + " | ".join(_f(PAPER_BIN_SHARES[b]) for b in ("low", "medium", "high")) + " |")
    return "\n".join(lines)


def bar_verdict(model: dict, baseline: dict, minutes: float | None) -> str:
    """The CPU tier's bar: >= 3 points mIoU_A over "amodal = visible", mIoU_O >= 30, <= 40 min."""
    d = model["mIoU_A"] - baseline["mIoU_A"]
    o = model["mIoU_O"] or 0.0
    need_a, need_o = CPU_TIER["delta_mIoU_A"], CPU_TIER["mIoU_O"]
    verdict_a = "meets" if d >= need_a else f"misses by {need_a - d:.2f} points"
    verdict_o = "meets" if o >= need_o else f"misses by {need_o - o:.2f} points"
    parts = [f"mIoU_A {model['mIoU_A']:.2f} vs {baseline['mIoU_A']:.2f} for amodal = visible: {d:+.2f} points "
             f"({verdict_a} the +3 bar)", f"mIoU_O {o:.2f} ({verdict_o} the 30 bar)"]
    if minutes is not None:
        within = "within" if minutes <= CPU_TIER["minutes_on_2_cores"] else "over"
        parts.append(f"{minutes:.1f} min of CPU time / 2 cores ({within} the 40 min bar)")
    return "; ".join(parts)


def tier_line(model: dict, baseline: dict, minutes: float | None, records: list[dict]) -> str:
    """The CPU tier's bar for a run trained on the CPU; for a GPU run, where it trained instead."""
    end = next((r for r in reversed(records) if r.get("kind") == "end"), {})
    if str(end.get("device", "cpu")).startswith("cuda"):
        return (f"Trained on {end.get('gpu') or end['device']} ({end.get('precision', '')}); the CPU-tier bar "
                f"does not apply to a GPU run.")
    return f"CPU-tier bar: {bar_verdict(model, baseline, minutes)}."


def pick_instances(data, n: int) -> list[int]:
    """Val instances with a large hidden part (occlusion 15-75 %), at most two per image."""
    cands = []
    for i in range(len(data.instances)):
        a, v = data.masks(i)
        rate = occlusion_rate(a, v)
        if 0.15 <= rate <= 0.75:
            cands.append((int((a & ~v).sum()), i))
    per_image: dict[int, int] = {}
    chosen = []
    for _, i in sorted(cands, reverse=True):
        img = data.instances[i].image_id
        if per_image.get(img, 0) < 2:
            chosen.append(i)
            per_image[img] = per_image.get(img, 0) + 1
        if len(chosen) == n:
            break
    return chosen


def _tile(rgb_crop: np.ndarray, mask: np.ndarray | None, colour, size: int, second=None) -> Image.Image:
    """An RGB crop, dimmed, with ``mask`` (and ``second``) painted over it."""
    base = rgb_crop.astype(np.float32)
    if mask is not None:
        base = base * 0.45
        for m, c in ((mask, colour), second or (None, None)):
            if m is not None:
                base[m] = base[m] * 0.3 + np.array(c, np.float32) * 0.7
    img = Image.fromarray(base.clip(0, 255).astype(np.uint8))
    return img.resize((size, size), Image.BILINEAR)


def contact_sheet(checkpoint: Path, dataset: Path, n: int = 8, tile: int = 112) -> tuple[Image.Image, list[dict]]:
    """Val predictions on instances whose hidden parts are large; rows of five tiles."""
    ann, root = resolve_split(dataset, "val")
    data = load_annotations(ann, root)
    predictor = Predictor.from_checkpoint(checkpoint, device="cpu", batch_size=16)
    picks = pick_instances(data, n)
    titles = ["RGB crop", "visible (input)", "predicted amodal", "predicted occluded", "ground truth"]
    pad, head = 6, 18
    width = pad + len(titles) * (tile + pad) + 230
    sheet = Image.new("RGB", (width, head + max(1, len(picks)) * (tile + pad) + pad), (255, 255, 255))
    draw = ImageDraw.Draw(sheet)
    for c, t in enumerate(titles):
        draw.text((pad + c * (tile + pad), 4), t, fill=(0, 0, 0))
    rows = []
    for r, i in enumerate(picks):
        inst = data.instances[i]
        info = data.images[inst.image_id]
        rgb = read_rgb(info.path)
        amodal, visible = data.masks(i)
        depth = image_depth_m(info, predictor.depth_source) if predictor.takes_depth else None
        pred = predictor.predict(rgb, visible[None], depth=depth)
        pa, po = pred.amodal[0], pred.occluded[0]
        # Show a square-ish region around the crop the model saw.
        x0, y0, x1, y1 = crop_box(inst.visible_bbox, predictor.crop, info.height, info.width)
        x0, y0, x1, y1 = min(x0, int(inst.amodal_bbox[0])), min(y0, int(inst.amodal_bbox[1])), \
            max(x1, int(inst.amodal_bbox[0] + inst.amodal_bbox[2])), max(y1, int(inst.amodal_bbox[1] + inst.amodal_bbox[3]))
        cut = (slice(y0, y1), slice(x0, x1))
        crop = rgb[cut]
        occ_gt = amodal & ~visible
        tiles = [
            _tile(crop, None, None, tile),
            _tile(crop, visible[cut], (40, 120, 255), tile),
            _tile(crop, pa[cut], (40, 200, 60), tile),
            _tile(crop, po[cut], (230, 40, 40), tile),
            _tile(crop, visible[cut], (40, 120, 255), tile, second=(occ_gt[cut], (230, 40, 40))),
        ]
        y = head + r * (tile + pad)
        for c, t in enumerate(tiles):
            sheet.paste(t, (pad + c * (tile + pad), y))
        scores = {"image": info.path.name, "ann_id": inst.ann_id, "occlusion_%": round(100 * occlusion_rate(amodal, visible), 1),
                  "IoU_A": round(100 * iou(pa, amodal), 1), "IoU_O": round(100 * iou(po, occ_gt), 1),
                  "IoU_A amodal=visible": round(100 * iou(visible, amodal), 1)}
        rows.append(scores)
        text = (f"{scores['image']} ann {inst.ann_id}\noccluded {scores['occlusion_%']:.0f} %\n"
                f"IoU_A {scores['IoU_A']:.0f} (A=V: {scores['IoU_A amodal=visible']:.0f})\nIoU_O {scores['IoU_O']:.0f}")
        draw.multiline_text((pad + len(titles) * (tile + pad), y + 4), text, fill=(0, 0, 0))
    legend = "blue: visible, green: predicted amodal, red: (predicted) occluded; ground truth = visible + occluded"
    out = Image.new("RGB", (sheet.width, sheet.height + 16), (255, 255, 255))
    out.paste(sheet, (0, 0))
    ImageDraw.Draw(out).text((pad, sheet.height), legend, fill=(80, 80, 80))
    return out, rows


def _sensor_name(dataset: Path) -> str:
    """``kind profile`` of the sensor an export's depth_sensor_file came from (its first val record)."""
    try:
        first = json.loads((dataset / "annotations" / "val.json").read_text())["images"][0]
    except (OSError, ValueError, KeyError, IndexError):
        return ""
    ds = first.get("depth_sensor")
    return " ".join(str(ds[k]) for k in ("kind", "profile") if k in ds) if isinstance(ds, dict) else ""


def _val_rgb_digests(dataset: Path) -> list:
    """The SHA-256 of each val image's RGB file, from its record (this project's exports), else its name."""
    images = json.loads((dataset / "annotations" / "val.json").read_text())["images"]
    return [(im.get("sha256") or {}).get(im["file_name"], im["file_name"]) for im in images]


def sensor_depth_stats(dataset: Path, split: str = "val") -> dict | None:
    """How a split's sensor depth compares with its ideal depth, read as the trainer reads both.

    Over every pixel of the split's images that name a ``depth_sensor_file``: ``invalid_%`` (the
    sensor gave 0), and where both the sensor and the ideal depth have a value,
    ``median_error_mm`` (median |sensor - ideal|) and ``over_1cm_%`` (the share of those pixels
    more than 1 cm off). None when no image names sensor depth.
    """
    ann, root = resolve_split(dataset, split)
    data = load_annotations(ann, root)
    pixels = invalid = 0
    errors = []
    for info in data.images.values():
        if info.depth_file("sensor") is None or info.depth_scale_mm is None:
            continue
        sensor = image_depth_m(info, "sensor")
        pixels += sensor.size
        invalid += int((sensor <= 0).sum())
        if info.depth_file("ideal") is not None:
            ideal = read_depth_m(info.depth_file("ideal"), info.depth_scale_mm, info.height, info.width)
            both = (sensor > 0) & (ideal > 0)
            errors.append(np.abs(sensor[both] - ideal[both]))
    if not pixels:
        return None
    err = np.concatenate(errors) if errors else np.zeros(0)
    return {"images": sum(1 for i in data.images.values() if i.depth_file("sensor") is not None),
            "invalid_%": 100.0 * invalid / pixels,
            "median_error_mm": float(np.median(err)) * 1000.0 if err.size else None,
            "over_1cm_%": 100.0 * float((err > 0.01).mean()) if err.size else None}


def sensor_depth_line(name: str, stats: dict | None) -> str:
    """One sentence of ``sensor_depth_stats`` for the report."""
    if stats is None:
        return f"{name}: no sensor depth"
    where = (f"median error {stats['median_error_mm']:.1f} mm where valid, {stats['over_1cm_%']:.1f} % of the valid "
             f"pixels more than 1 cm off" if stats["median_error_mm"] is not None else "no ideal depth to compare with")
    return f"{name}: {stats['invalid_%']:.1f} % of the pixels invalid, {where}"


def depth_table(exp) -> str:
    """RGB, RGB + ideal depth and RGB + sensor depth (per profile), scored on one held-out split."""
    rows, base, first = [], None, exp.variants[0]
    for v in exp.variants:
        result = json.loads(v.eval_file.read_text())["results"]
        base = base or result["amodal = visible"]
        model = next(r for k, r in result.items() if k != "amodal = visible")
        source = {"none": "-", "ideal": "depth_file (renderer)"}.get(v.depth) or (
            f"depth_sensor_file ({_sensor_name(v.dataset) or v.profile or 'sensor'})")
        rows.append((v.label, source, model))
    rows.append(("amodal = visible", "-", base))
    head = ("| model | depth input | mIoU_A | mIoU_V | mIoU_O | " + " | ".join(f"mIoU_O {BIN_TITLES[b]}" for b in BINS)
            + " |")
    lines = [head, "|" + "---|" * (5 + len(BINS))]
    for name, source, r in rows:
        lines.append(f"| {name} | {source} | {_f(r['mIoU_A'])} | {_f(r['mIoU_V'])} | {_f(r['mIoU_O'])} | "
                     + " | ".join(_f(r["bins"][b]["mIoU_O"]) for b in BINS) + " |")
    lines.append("| instances per bin, this val split (%) | | | | | "
                 + " | ".join(_f(base["bins"][b]["share"]) for b in BINS) + " |")
    sensors = [v for v in exp.variants if v.depth == "sensor"]
    if sensors:
        lines.append("")
        lines.append("Sensor depth of the val images against the ideal depth (the trainer's reader, "
                     "`depth_sensor/` against `depth/`):")
        lines.append("")
        lines += [f"- {sensor_depth_line(_sensor_name(v.dataset) or v.profile or 'sensor', sensor_depth_stats(v.dataset))}"
                  for v in sensors]
    same = {str(v.dataset) for v in exp.variants}
    if len(same) > 1:
        ref = _val_rgb_digests(first.dataset)
        alike = all(_val_rgb_digests(Path(d)) == ref for d in same)
        lines.append("")
        lines.append(f"The sensor rows' datasets were rendered from the same preset and seed with another "
                     f"[depth_sensor]: their val RGB images are {'the same files (same SHA-256)' if alike else 'NOT the same as OUT/dataset: compare with care'}.")
    return "\n".join(lines)


def held_out_check(dataset: Path) -> dict:
    """Object models (``asset``) in each split and how many the val split shares with train."""
    assets = {}
    for split in ("train", "val"):
        with open(dataset / "annotations" / f"{split}.json") as f:
            anns = json.load(f)["annotations"]
        assets[split] = {a.get("asset") for a in anns}
    if None in assets["train"] or None in assets["val"]:
        return {"known": False}
    shared = sorted(assets["train"] & assets["val"])
    return {"known": True, "train_models": len(assets["train"]), "val_models": len(assets["val"]), "shared": shared}


def _png_bytes(img: Image.Image) -> bytes:
    buf = io.BytesIO()
    img.save(buf, format="PNG")
    return buf.getvalue()


def _write(path: Path, text: str) -> None:
    atomic_write(str(path), text.encode())


def timings_table(stages: dict) -> tuple[str, float, float]:
    lines = ["| stage | wall s | process CPU s | CPU s / 2 cores | runs |", "|---|---|---|---|---|"]
    wall = cpu = 0.0
    order = ("render", "train", "evaluate", "report")
    for name in sorted(stages, key=lambda n: (order.index(n.split(" ")[0]) if n.split(" ")[0] in order else 9, n)):
        st = stages[name]
        wall, cpu = wall + st["wall_s"], cpu + st["cpu_s"]
        lines.append(f"| {name} | {st['wall_s']:.0f} | {st['cpu_s']:.0f} | {st['cpu_s'] / 2:.0f} | {st['runs']} |")
    lines.append(f"| total | {wall:.0f} | {cpu:.0f} | {cpu / 2:.0f} | |")
    return "\n".join(lines), wall, cpu


def write_report(exp, timings_only: bool = False) -> Path:
    """Write OUT/report from the experiment's evaluation, training log and configs."""
    rd = exp.report_dir
    rd.mkdir(parents=True, exist_ok=True)
    timing_md, wall, cpu = timings_table(exp.state["stages"])
    if timings_only:
        readme = (rd / "README.md").read_text()
        start, end = readme.index("<!-- timings -->"), readme.index("<!-- /timings -->")
        _write(rd / "README.md", readme[:start] + "<!-- timings -->\n" + timing_md + "\n" + readme[end:])
        return rd
    result = json.loads((rd / "eval.json").read_text())
    model_name = f"{exp.resolved_train.model.name} (this run)"
    rows = table_rows(result, model_name)
    model, baseline = rows[0][1], rows[1][1]
    shares = {b: model["bins"][b]["share"] for b in BINS}
    table = markdown_table(rows, shares)
    _write(rd / "table.md", table + "\n")
    _write(rd / "table.txt", format_table(result["dataset"], {n: r for n, r in rows[:2]}) + "\n")
    log = exp.train_dir / "log.jsonl"
    records = read_jsonl(log) if log.is_file() else []
    png = rd / ".curves.png"
    plot_curves(log, png)
    png.replace(rd / "curves.png")
    sheet, picked = contact_sheet(exp.train_dir / "last.pt", exp.dataset)
    atomic_write(str(rd / "contact_sheet.png"), _png_bytes(sheet))
    _write(rd / "contact_sheet.json", json.dumps(picked, indent=2) + "\n")
    if (exp.dataset / "config.toml").is_file():
        _write(rd / "render_config.toml", (exp.dataset / "config.toml").read_text())
    if (exp.train_dir / "config.toml").is_file():
        _write(rd / "train_config.toml", (exp.train_dir / "config.toml").read_text())
    cmds = exp.commands()
    exp_cmd = [exp.python, "-m", "train.experiment", "--train-config", str(exp.train_config), "--out", str(exp.out)]
    exp_cmd += ["--dataset", str(exp.external)] if exp.external else ["--preset", str(exp.preset)]
    exp_cmd += ["--render-jobs", str(exp.render_jobs)] if not exp.external and exp.render_jobs != 1 else []
    exp_cmd += [x for s in exp.render_set for x in ("--render-set", s)] + [x for s in exp.train_set for x in ("--set-train", s)]
    exp_cmd += ["--depth-inputs", ",".join(exp.depth_inputs)] if exp.depth_inputs != ["none"] else []
    exp_cmd += [x for p in exp.sensor_profiles for x in ("--sensor-profile", p)]
    sh = ["#!/bin/sh", "# Rerun the experiment (resumes; each finished stage is skipped) or any one stage.", "set -e",
          f"cd {shlex.quote(str(Path(__file__).resolve().parents[1]))}", "", "# the whole experiment", shlex.join(exp_cmd)]
    for name, cmd in cmds.items():
        sh += ["", f"# {name}", shlex.join(cmd)]
    _write(rd / "commands.sh", "\n".join(sh) + "\n")
    (rd / "commands.sh").chmod(0o755)
    train_recs = [r for r in records if r.get("kind") == "train" and r.get("samples_per_s")]
    rate = statistics.median(r["samples_per_s"] for r in train_recs[1:] or train_recs) if train_recs else None
    held = held_out_check(exp.dataset)
    counts = {s: json.loads((exp.dataset / "annotations" / f"{s}.json").read_text()) for s in ("train", "val")}
    held_line = (f"{held['train_models']} object models in train, {held['val_models']} in val, "
                 f"{len(held['shared'])} shared" + (f" ({', '.join(held['shared'][:5])})" if held["shared"] else "")
                 if held["known"] else "object models per split unknown (the annotations carry no 'asset')")
    minutes = None if exp.external else cpu / 2 / 60  # an external dataset's render time is not known here
    cfg = exp.resolved_train
    readme = f"""# Experiment report: {exp.out}

Dataset `{exp.dataset}`: train {len(counts['train']['images'])} images / {len(counts['train']['annotations'])} instances,
val {len(counts['val']['images'])} images / {len(counts['val']['annotations'])} instances; {held_line}.
Model `{cfg.model.name}`, {cfg.data.crop_size}x{cfg.data.crop_size} crops, {cfg.train.max_steps or cfg.train.epochs} {'steps' if cfg.train.max_steps else 'epochs'},
batch {cfg.optim.batch_size}, AdamW lr {cfg.optim.lr:g}; evaluated with ViTA-Seg's protocol on the val split
(`train.evaluate`, values in %). The paper's rows are its ViTA-SimData numbers (ViT-B, 383 train
images, COCOA pre-training; no per-bin values published), for reference, not a like-for-like comparison.

{table}

{tier_line(model, baseline, minutes, records)}

Training throughput: {f'{rate:.1f} samples/s (median over the log)' if rate else 'n/a'}.

Time per stage (wall clock on this machine; process CPU seconds of the stage's processes):

<!-- timings -->
{timing_md}
<!-- /timings -->

Files: `curves.png` (loss, validation mIoU), `contact_sheet.png` (val instances with large hidden
parts: RGB crop, visible input, predicted amodal, predicted occluded, ground truth; scores in
`contact_sheet.json`), `table.md` / `table.txt`, `eval.json`, `render_config.toml` / `train_config.toml`
(resolved), `commands.sh` (each stage's command).
"""
    if len(exp.variants) > 1:  # the RGB-D comparison (train.experiment --depth-inputs)
        dt = depth_table(exp)
        _write(rd / "depth_table.md", dt + "\n")
        readme += f"""
## Depth as input

One model per depth input, the same model, recipe and steps, trained on the same train split and
scored on the same held-out val split (`train.evaluate`, values in %; each row's own
`eval*.json`). Depth enters as two channels after RGB and the visible mask (relative depth,
validity; docs/train.md "RGB-D input").

{dt}
"""
    _write(rd / "README.md", readme)
    return rd
