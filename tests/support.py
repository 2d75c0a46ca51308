"""Helpers the test modules import (``from support import ROOT, render_cli``).

They live here rather than in conftest.py: a sub-folder's conftest.py would shadow the
name ``conftest`` for modules collected after it.
"""

import json
import os
import subprocess
import sys

import numpy as np

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
# `make setup` installs the project (pip install -e .); this keeps the tests runnable from a
# checkout whose venv lacks that install (e.g. a worktree sharing another checkout's venv).
if ROOT not in sys.path:
    sys.path.insert(0, ROOT)


def render_cli(out_dir, *args, preset="presets/quick.toml", timeout=900) -> subprocess.CompletedProcess:
    """Run ``python pipeline/render.py`` in a fresh process, as a batch user would."""
    return subprocess.run(_render_argv(out_dir, args, preset), capture_output=True, text=True, timeout=timeout,
                          cwd=ROOT)


def _render_argv(out_dir, args, preset: str) -> list:
    return [sys.executable, os.path.join(ROOT, "pipeline", "render.py"), "--preset",
            os.path.join(ROOT, preset) if not os.path.isabs(preset) else preset, "--out", str(out_dir), *args]


def render_killed_after(out_dir, prefix: str, *args, preset="presets/quick.toml") -> int:
    """Start ``python pipeline/render.py`` as :func:`render_cli` does and SIGKILL it as soon as it
    prints a line starting with ``prefix`` (e.g. ``"[1/5]"``: one image written, the next in
    flight); returns the exit status (``-SIGKILL`` when the kill landed)."""
    import signal

    proc = subprocess.Popen(_render_argv(out_dir, args, preset), cwd=ROOT, stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, text=True)
    try:
        for line in proc.stdout:
            if line.startswith(prefix):
                break
        proc.send_signal(signal.SIGKILL)
    finally:
        proc.kill()
        proc.wait(timeout=60)
    return proc.returncode


# Five tiny images with a plain grey world (the HDRI's importance map costs time per image).
TINY = ["--num", "5", "--set", "camera.width_px=64", "--set", "camera.height_px=48",
        "--set", "objects.count=[4,6]", "--set", "lighting.hdris=[]"]


def dataset_files(root) -> dict:
    """{relative path: content} of a dataset without its shards; only the creation time is left out."""
    out = {}
    for dirpath, dirs, files in os.walk(root):
        if os.path.samefile(dirpath, root) and "shards" in dirs:
            dirs.remove("shards")
        for name in files:
            rel = os.path.relpath(os.path.join(dirpath, name), root)
            with open(os.path.join(dirpath, name), "rb") as fh:
                data = fh.read()
            if rel.startswith("annotations" + os.sep):
                data = json.loads(data)
                data["info"].pop("date_created")
            elif rel == "config.toml":
                data = b"\n".join(line for line in data.splitlines() if not line.startswith(b"created = "))
            out[rel] = data
    return out


def until_stopped(stop_file, before: str = "", bound_s: float = 120.0) -> str:
    """Python source of a stand-in for a long job: after ``before`` it runs until ``stop_file``
    exists, which the test writes when it is done (so the job has no length of its own to
    wait out). ``bound_s`` only ends an orphan whose stop under test failed before the test
    could write the file; tests stop the job themselves and wait on its state."""
    return (f"import os, time\n{before}\ndeadline = time.monotonic() + {bound_s}\n"
            f"while not os.path.exists({str(stop_file)!r}) and time.monotonic() < deadline:\n"
            f"    time.sleep(0.05)\n")


def process_alive(pid: int) -> bool:
    """The process ``pid`` exists and has not exited (a zombie has)."""
    try:
        with open(f"/proc/{pid}/stat") as fh:
            return fh.read().rsplit(")", 1)[1].split()[0] != "Z"
    except OSError:
        return False


def uncompressed_rle(mask) -> dict:
    """COCO's uncompressed RLE of ``mask`` ((H, W) bool), written out by hand as an independent
    encoder: run lengths over the pixels in column-major order, the first run background."""
    counts, cur, n = [], 0, 0
    for v in mask.astype(np.uint8).flatten(order="F"):
        if v != cur:
            counts.append(n)
            cur, n = v, 0
        n += 1
    counts.append(n)
    return {"size": list(mask.shape), "counts": counts}


def image_instances(root, split="val", instance=0):
    """One image of a dataset export read as the trainer reads it, the image of instance
    ``instance`` (an index into the split's instances) of ``split``.

    Returns:
        (image id, RGB (H, W, 3) uint8, visible masks (K, H, W) bool of the image's K instances).
    """
    from train.data import load_annotations, read_rgb, resolve_split

    data = load_annotations(*resolve_split(root, split))
    image_id = data.instances[instance].image_id
    visible = np.stack([data.masks(i)[1] for i, inst in enumerate(data.instances) if inst.image_id == image_id])
    return image_id, read_rgb(data.images[image_id].path), visible


def error_lines(text: str) -> list:
    """The ``error:`` lines of a process's output (a refused command prints exactly one)."""
    return [line for line in text.splitlines() if line.startswith("error:")]


def one_error_line(err: str, also: str = "") -> str:
    """A refused command's one ``error:`` line of ``err``, with no traceback in ``err`` or ``also``
    (its other stream)."""
    assert "Traceback" not in err + also, err[-3000:]
    lines = error_lines(err)
    assert len(lines) == 1, err[-3000:]
    return lines[0]
