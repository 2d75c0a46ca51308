"""benchmarks/occlusion_target.py: its report applies the run's own choice and prediction to measured counts."""

import json

import numpy as np

from benchmarks.occlusion_target import PAPER, main
from pipeline.core.targets.occlusion_target import largest_gap


def _counts(tmp_path, rng, drops=16, k=5):
    """A counts file as ``summary`` writes it: drops whose shares vary like vita_simdata's (about 52 / 20 / 28 %)."""
    def drop():
        return rng.multinomial(17, rng.dirichlet(np.array([52.0, 20.0, 28.0]) / 4)).tolist()
    data = {"seeds": {"2025": {"pool": [drop() for _ in range(40)],
                               "drops": {str(d): [drop() for _ in range(k)] for d in range(drops)}}}}
    path = tmp_path / "counts.json"
    path.write_text(json.dumps(data))
    return str(path)


def test_the_report_reaches_the_paper_and_refuses_kins_as_the_run_would(tmp_path, capsys):
    path = _counts(tmp_path, np.random.default_rng(2))
    assert main(["report", "--counts", path, "--candidates", "5", "--num", "16"]) == 0
    rows = [line.split(" | ") for line in capsys.readouterr().out.splitlines() if line.startswith("| 2025")]
    by_target = {r[1].split()[0]: r for r in rows}
    assert set(by_target) == {"vita_simdata", "kins", "cocoa"}
    vita = by_target["vita_simdata"]
    assert vita[3] == "16" and vita[4] == "no"  # two whole groups of 8; the prediction meets the target
    reached = [float(x) for x in vita[6].split(" / ")]
    assert largest_gap(reached, PAPER) < 4.0
    assert by_target["kins"][4] == "yes"  # 45 % medium is out of reach of these drops
    out = tmp_path / "bars.png"
    assert main(["picture", "--counts", path, "--candidates", "5", "--num", "16", "--out", str(out)]) == 0
    assert out.stat().st_size > 1000
