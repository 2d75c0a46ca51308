"""benchmarks/labels.py's arithmetic on made-up passes (its renders run in the benchmark itself)."""

import numpy as np
import pytest

from benchmarks.labels import erode, family_table, instance_rows, luma_gradient, region_table


def test_luma_gradient_of_a_ramp_is_its_slope():
    ramp = np.repeat(np.arange(0, 200, 10, dtype=np.uint8)[None, :, None], 3, axis=2).repeat(5, 0)
    assert luma_gradient(ramp)[2, 3:-3] == pytest.approx(10 / 255)


def test_erode_drops_the_border_and_the_edge():
    mask = np.ones((5, 6), bool)
    inner = erode(mask)
    assert inner.sum() == 3 * 4 and not inner[0].any() and not inner[:, -1].any()


def test_rows_and_tables_split_printed_pixels_from_the_rest():
    ids = np.zeros((12, 12), int)
    ids[1:11, 1:11] = 1  # one 10 x 10 bottle: 8 x 8 inner pixels
    coverage = np.zeros((12, 12), bool)
    coverage[:, :6] = True  # its visible columns 1-5 of 1-10 show print, inner 2-5 of 2-9: half
    off = np.full((12, 12), 0.01)
    on = off.copy()
    on[coverage] = 0.04  # the print quadruples the gradient where it covers, the rest keeps it
    rows = instance_rows(ids, {1: "bottle", 2: "jar"}, on, off, coverage, min_visible=10)
    assert [r["family"] for r in rows] == ["bottle"]  # the jar has no pixels
    r = rows[0]
    assert (r["px"], r["printed_px"]) == (64, 32) and r["printed"] == pytest.approx(0.5)
    n, g_off, g_on, ratio, share = family_table(rows)["bottle"]
    assert (n, g_off, g_on) == (1, pytest.approx(0.01), pytest.approx(0.025))
    assert ratio == pytest.approx(2.5) and share == 1.0
    printed, on_print, on_rest = region_table(rows)["bottle"]
    assert printed == pytest.approx(0.5) and on_print == pytest.approx(4.0) and on_rest == pytest.approx(1.0)


def test_a_family_printed_all_over_has_no_rest_ratio():
    ids = np.ones((6, 6), int)
    coverage = np.ones((6, 6), bool)
    rows = instance_rows(ids, {1: "pouch"}, np.full((6, 6), 0.02), np.full((6, 6), 0.01), coverage, 1)
    printed, on_print, on_rest = region_table(rows)["pouch"]
    assert printed == 1.0 and on_print == pytest.approx(2.0) and np.isnan(on_rest)
