"""The grain-free clean sources (tools/lab/clean.py) and eval_clean's truths."""

import numpy as np
import pytest
from lab.clean import CleanSource, _mosaics, area_mean, layout


def test_area_mean_averages_whole_cells(rng):
    img = rng.random((7, 9, 3))
    out = area_mean(img, 2)
    assert out.shape == (3, 4, 3)
    np.testing.assert_allclose(out[1, 2], img[2:4, 4:6].mean(axis=(0, 1)))
    # white noise of σ over f×f cells: σ / f
    noise = rng.standard_normal((600, 600, 1))
    assert np.std(area_mean(noise, 3)) == pytest.approx(1 / 3, rel=0.02)


def test_layouts_and_mosaic_keep_the_pixels(rng):
    img = rng.random((40, 50, 3))
    tiled = layout(img, "tile", (100, 120))
    assert tiled.shape == (100, 120, 3)
    np.testing.assert_array_equal(tiled[:40, :50], img)
    np.testing.assert_array_equal(tiled[40:80, :50], img[::-1])
    with pytest.raises(ValueError, match="layout"):
        layout(img, "nope")
    srcs = [CleanSource(f"s{k}", "nam", "?", rng.random((30 + k, 32, 3)), 2,
                        {"total": 0.1 * k}) for k in range(7)]
    mos = _mosaics(srcs)
    assert len(mos) == 7
    assert mos[0].image.shape == (60, 90, 3)
    np.testing.assert_array_equal(mos[6].image[30:, 60:], srcs[4].image[:30, :30])  # 6+4 mod 7
    # the quadratic mean of its six cells' floors
    assert mos[0].floor["total"] == pytest.approx(np.sqrt(np.mean((0.1 * np.arange(6)) ** 2)))


def test_stack_truth_differs_from_the_clean_axis_only_at_high_noise(load_tool):
    ec = load_tool("eval_clean")
    lo_clean, lo_stack = ec.file_truth(0.01, 0.002, "file"), ec.file_truth(0.01, 0.002, "stack")
    mid = slice(96, 160)
    assert np.median(lo_stack[:, mid] / lo_clean[:, mid]) == pytest.approx(1.0, abs=0.02)
    hi_clean, hi_stack = ec.file_truth(0.16, 0.06, "file"), ec.file_truth(0.16, 0.06, "stack")
    bright = slice(200, 220)
    # E f(L + n) < f(L) toward white: the mean-indexed σ is lower there
    assert np.median(hi_stack[:, bright] / hi_clean[:, bright]) < 0.985
