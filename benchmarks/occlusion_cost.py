"""What an occlusion target costs: images per hour with the target on against off, whole process.

One interleaved run: for each round, ``pipeline/render.py`` renders the same preset and seed
into a fresh folder without a target, then with ``occlusion.target`` (the paper's
ViTA-SimData shares by default), alternating, so that the machine's load falls on both alike.
The time is the whole process (start-up, calibration, candidates' physics and masks, the
photoreal renders, writing). Prints images per hour of each, their ratio, and the candidate
drops judged per kept image (calibration drops included), read from the run's own log.

    python benchmarks/occlusion_cost.py --num 16 --rounds 2
    python benchmarks/occlusion_cost.py --num 8 --set render.samples=16 --target 43.5,33.69,22.81
"""

from __future__ import annotations

import argparse
import os
import re
import shutil
import subprocess
import sys
import time

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
PAPER = "43.5,33.69,22.81"
_PHYSICS = re.compile(r"^\[\d+/\d+\] .* s/image \(physics ([0-9.]+),", re.M)


def _run(preset, out, num, seed, sets) -> tuple[float, str]:
    cmd = [sys.executable, os.path.join(ROOT, "pipeline", "render.py"), "--preset", preset, "--out", out,
           "--num", str(num), "--seed", str(seed)]
    for s in sets:
        cmd += ["--set", s]
    print("$ " + " ".join(cmd[1:]), flush=True)
    t = time.perf_counter()
    proc = subprocess.run(cmd, capture_output=True, text=True, cwd=ROOT)
    dt = time.perf_counter() - t
    if proc.returncode not in (0, 1):  # 1: a target missed over a few images still renders them all
        raise SystemExit(f"error: {out}: render.py exited {proc.returncode}: {proc.stderr.strip()[-500:]}")
    return dt, proc.stdout


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--preset", default=os.path.join(ROOT, "presets", "vita_simdata.toml"))
    p.add_argument("--num", type=int, default=16, help="images per run (default 16: two groups of 8)")
    p.add_argument("--rounds", type=int, default=1, help="off/on pairs, each with its own seed (default 1)")
    p.add_argument("--seed", type=int, default=2025, help="seed of the first round (default 2025)")
    p.add_argument("--target", default=PAPER, help=f"low,medium,high percent (default {PAPER})")
    p.add_argument("--set", action="append", default=[], metavar="SECTION.KEY=VALUE", help="for both runs")
    p.add_argument("--work", default=os.path.join(ROOT, "out", "occlusion_cost"))
    a = p.parse_args(argv)
    target = f"occlusion.target=[{a.target}]"
    off_s = on_s = cal_s = 0.0
    judged = cal_n = 0
    physics = {"off": [], "on": []}  # per rendered image, the progress line's physics seconds
    for r in range(a.rounds):
        seed = a.seed + r
        dirs = {k: os.path.join(a.work, f"{k}_s{seed}_n{a.num}") for k in ("off", "on")}
        for d in dirs.values():
            shutil.rmtree(d, ignore_errors=True)
        dt, log = _run(a.preset, dirs["off"], a.num, seed, [*a.set, "occlusion.target=[]"])
        off_s += dt
        physics["off"] += [float(x) for x in _PHYSICS.findall(log)]
        dt, log = _run(a.preset, dirs["on"], a.num, seed, [*a.set, target])
        on_s += dt
        physics["on"] += [float(x) for x in _PHYSICS.findall(log)]
        m = re.search(r"occlusion: (\d+) candidate drops judged", log)
        judged += int(m.group(1)) if m else 0
        cal = re.search(r"calibrated on (\d+) mask-only drops in (\d+) s", log)
        if cal:
            cal_n, cal_s = cal_n + int(cal.group(1)), cal_s + float(cal.group(2))
        print(f"round {r + 1}: off {off_s:.0f} s, on {on_s:.0f} s so far", flush=True)
    images = a.num * a.rounds
    off_rate, on_rate = 3600 * images / off_s, 3600 * images / on_s
    print(f"\n{images} images each: {off_rate:.1f} images/h without a target, {on_rate:.1f} with it; "
          f"ratio {on_rate / off_rate:.2f}; {judged / images:.2f} candidate drops judged per kept image "
          f"(calibration included)")
    if physics["off"] and physics["on"]:  # the kept drop's photoreal render takes over its judged settle
        off_p, on_p = (sum(physics[k]) / len(physics[k]) for k in ("off", "on"))
        print(f"physics before each photoreal render: {off_p:.2f} s per image without a target, {on_p:.2f} s with "
              f"it (the kept candidate's settled drop, built again without simulating)")
    if cal_n:
        steady = 3600 * images / (on_s - cal_s)
        print(f"without the calibration ({cal_n} drops, {cal_s:.0f} s, once per dataset): {steady:.1f} images/h, "
              f"ratio {steady / off_rate:.2f}; {(judged - cal_n) / images:.2f} candidate drops per kept image")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
