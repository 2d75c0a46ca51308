"""benchmarks/occlusion_model.py: the random-overlap ("dead leaves") occlusion distribution."""

import numpy as np
import pytest

from benchmarks.occlusion_model import main, occlusion_rates, shares


def test_shares_bin_at_20_and_50_percent():
    assert shares(np.array([0.0, 0.19, 0.2, 0.49, 0.5, 1.0])) == pytest.approx((100 / 3, 100 / 3, 100 / 3))


def test_rates_are_the_share_under_the_objects_above():
    rng = np.random.default_rng(0)
    assert np.all(occlusion_rates(1, (50, 100), (0.5, 0.9), (270, 360), 5, rng) == 0.0)
    # Two rectangles far larger than the bin: the top one is free, the bottom one is hidden whole.
    r = occlusion_rates(2, (5000, 5000), (1.0, 1.0), (100, 100), 3, rng)
    assert sorted(r.tolist()) == [0.0] * 3 + [1.0] * 3
    # More objects in the same bin hide more.
    few = occlusion_rates(5, (60, 160), (0.4, 0.9), (270, 360), 10, rng).mean()
    many = occlusion_rates(25, (60, 160), (0.4, 0.9), (270, 360), 10, rng).mean()
    assert many > few + 0.1


def test_command_prints_a_row_per_scale(capsys):
    assert main(["--trials", "2", "--scales", "1.0,2.0", "--length", "60,160", "--aspect", "0.4,0.9"]) == 0
    rows = [line for line in capsys.readouterr().out.splitlines() if line.startswith("| 60-160")]
    assert len(rows) == 2


def test_mix_draws_each_family_by_weight():
    from benchmarks.occlusion_model import OUTLINES, mix_rates, parse_mix

    assert parse_mix("slim_box:3,can") == (["slim_box", "can"], [3.0, 1.0])
    for bad in ("spoon", "can:x", "can:0"):
        with pytest.raises(Exception, match="--mix"):
            parse_mix(bad)
    # Two objects, each drawn "huge" (far larger than the bin) with probability p, else a can,
    # in random order: one of two huge ones is hidden whole, and a can is when a huge one lies
    # on it (half the time), so p / 2 of all instances are hidden whole.
    huge = lambda rng: (5000.0, 5000.0)  # noqa: E731
    for weight, p in ((1.0, 0.5), (3.0, 0.75)):
        rates = mix_rates(2, [huge, OUTLINES["can"]], [weight, 1.0], (270, 360), 1000, np.random.default_rng(0))
        assert np.mean(rates == 1.0) == pytest.approx(p / 2, abs=0.03)

def test_mix_command_prints_a_row_per_mix_and_scale(capsys):
    assert main(["--trials", "2", "--scales", "1.0,2.0", "--mix", "slim_box:2,can,bottle,carton", "--mix", "can"]) == 0
    rows = [line for line in capsys.readouterr().out.splitlines() if line.startswith("| slim_box:2, can:1")
            or line.startswith("| can:1 |")]
    assert len(rows) == 4
