"""benchmarks/depth_sensors.py cost: what each sensor adds, through the pipeline's own renders.

On the quick preset (a 64x48 image) the shares are not the default preset's: the test checks
that each profile's share is the sum the benchmark says it is and that the exit code follows
the verdicts it prints.
"""

import re
import subprocess
import sys

from support import ROOT


def test_cost_adds_each_sensors_data_passes_and_stage_to_the_ideal_image():
    proc = subprocess.run([sys.executable, "benchmarks/depth_sensors.py", "cost", "--preset", "presets/quick.toml",
                           "--pairs", "2", "--profiles", "azure_kinect_nfov_unbinned,realsense_d435"],
                          cwd=ROOT, capture_output=True, text=True, timeout=600)
    out = proc.stdout
    assert len(re.findall(r"pair \d/2: photoreal (with|without) the data passes", out)) == 4, out + proc.stderr
    ideal = float(re.search(r"physics and photoreal render: [\d.]+ s wall, ([\d.]+) s CPU", out).group(1))
    rows = re.findall(r"  (\w+) \((tof|active_stereo)\): data passes ([+-][\d.]+) s CPU, sensor stage [\d.]+ s wall / "
                      r"([\d.]+) s CPU: adds ([\d.]+) % to the ideal image \(target <= (\d+) %: (ok|FAIL)\)", out)
    assert [r[0] for r in rows] == ["azure_kinect_nfov_unbinned", "realsense_d435"], out
    for name, kind, passes, stage, share, target, verdict in rows:
        assert float(stage) > 0, (name, out)  # each sensor ran its own stage
        if kind == "active_stereo":
            assert float(passes) == 0.0  # stereo renders the ideal image's passes
        expected = 100 * (float(passes) + float(stage)) / ideal
        assert abs(float(share) - expected) <= 0.05 * expected + 0.2, (name, share, expected)
        assert verdict == ("ok" if float(share) <= float(target) else "FAIL")
    assert proc.returncode == (0 if all(r[6] == "ok" for r in rows) else 1)
