"""JSON-lines training log and a PNG of its loss and mIoU curves (drawn with Pillow)."""

from __future__ import annotations

import io
import json
import math
from pathlib import Path

from PIL import Image, ImageDraw

from pipeline.core.base.fileio import atomic_write

COLOURS = {"loss": (31, 119, 180), "mIoU_A": (214, 39, 40), "mIoU_O": (44, 160, 44), "mIoU_V": (148, 103, 189)}


def append_jsonl(path: str | Path, record: dict) -> None:
    """Append one JSON record as a line."""
    with open(path, "a") as f:
        f.write(json.dumps(record) + "\n")


def read_jsonl(path: str | Path) -> list[dict]:
    """The records of a JSON-lines file; a last line without its newline (an append a kill cut
    short) is left out, so a killed run still resumes (its resume rewrites the log without it)."""
    with open(path) as f:
        lines = f.read().split("\n")
    lines.pop()  # "" after the last newline, or the cut-short tail
    return [json.loads(line) for line in lines if line.strip()]


def _panel(draw: ImageDraw.ImageDraw, box, series: dict[str, list[tuple[float, float]]], title: str) -> None:
    x0, y0, x1, y1 = box
    draw.rectangle(box, outline=(0, 0, 0))
    draw.text((x0 + 4, y0 - 14), title, fill=(0, 0, 0))
    points = [p for s in series.values() for p in s]
    if not points:
        draw.text((x0 + 10, y0 + 10), "no data yet", fill=(0, 0, 0))
        return
    xs, ys = [p[0] for p in points], [p[1] for p in points]
    xmin, xmax = min(xs), max(xs) if max(xs) > min(xs) else min(xs) + 1
    ymin, ymax = min(ys), max(ys) if max(ys) > min(ys) else min(ys) + 1
    sx = lambda v: x0 + 5 + (v - xmin) / (xmax - xmin) * (x1 - x0 - 10)  # noqa: E731
    sy = lambda v: y1 - 5 - (v - ymin) / (ymax - ymin) * (y1 - y0 - 10)  # noqa: E731
    draw.text((x0 + 4, y1 + 2), f"step {xmin:g}", fill=(0, 0, 0))
    draw.text((x1 - 70, y1 + 2), f"step {xmax:g}", fill=(0, 0, 0))
    draw.text((x1 + 4, y0), f"{ymax:.3g}", fill=(0, 0, 0))
    draw.text((x1 + 4, y1 - 10), f"{ymin:.3g}", fill=(0, 0, 0))
    for i, (name, pts) in enumerate(series.items()):
        colour = COLOURS.get(name, (0, 0, 0))
        draw.text((x0 + 8 + 70 * i, y0 + 4), name, fill=colour)
        coords = [(sx(x), sy(y)) for x, y in pts]
        if len(coords) > 1:
            draw.line(coords, fill=colour, width=2)
        for cx, cy in coords[-1:] if len(coords) > 1 else coords:
            draw.ellipse((cx - 2, cy - 2, cx + 2, cy + 2), fill=colour)


def plot_curves(log_path: str | Path, png_path: str | Path) -> Path:
    """Draw training loss and validation mIoU (percent) against the optimiser step.

    Returns:
        ``png_path``.
    """
    records = read_jsonl(log_path)
    loss = [(r["step"], r["loss"]) for r in records if r.get("kind") == "train"]
    val = [r for r in records if r.get("kind") == "val"]
    miou = {k: [(r["step"], r[k]) for r in val if r.get(k) is not None] for k in ("mIoU_A", "mIoU_O", "mIoU_V")}
    img = Image.new("RGB", (900, 380), (255, 255, 255))
    draw = ImageDraw.Draw(img)
    _panel(draw, (20, 30, 400, 350), {"loss": loss}, "training loss")
    _panel(draw, (470, 30, 850, 350), miou, "validation mIoU (%)")
    buf = io.BytesIO()
    img.save(buf, format="PNG")
    atomic_write(str(png_path), buf.getvalue())  # a kill mid-write leaves the last whole picture
    return Path(png_path)


def format_duration(seconds: float) -> str:
    """``h:mm:ss`` (``m:ss`` under an hour; ``?`` when unknown) for progress lines."""
    if seconds is None or not math.isfinite(seconds):
        return "?"
    total = int(round(max(seconds, 0.0)))
    h, rest = divmod(total, 3600)
    m, sec = divmod(rest, 60)
    return f"{h}:{m:02d}:{sec:02d}" if h else f"{m}:{sec:02d}"
