"""The real JPEG burst end to end: stack with registration and drift correction, then each
frame's single-image estimate compared with it (``stacks/jpeg_burst_canon_s95_iso3200``).

Central 1024 x 1024 crops of the 9 frames keep the test to seconds; the shifts and
drift are those of the whole frames (``tools/plot_burst.py`` runs the full frames).
"""

from __future__ import annotations

import json

import numpy as np
import pytest

import camnoise

burst = [pytest.mark.shared_data, pytest.mark.slow]

BURST = "stacks/jpeg_burst_canon_s95_iso3200"
CROP = 1024


def _marked(fn):
    for m in burst:
        fn = m(fn)
    return fn


@pytest.fixture(scope="module")
def crops(shared_data):
    files = sorted((shared_data / BURST).glob("*.JPG"))
    if len(files) != 9:
        pytest.skip(f"expected the 9 frames of {BURST} under {shared_data}; got {len(files)}")
    out = []
    for f in files:
        a = camnoise.read_image(str(f)).data
        r0, c0 = (a.shape[0] - CROP) // 2, (a.shape[1] - CROP) // 2
        out.append(np.ascontiguousarray(a[r0:r0 + CROP, c0:c0 + CROP]))
    assert all(c.dtype == np.uint8 and c.shape == (CROP, CROP, 3) for c in out)
    return out


@pytest.fixture(scope="module")
def stack(crops):
    return camnoise.measure_stack_nlf(
        crops, camnoise.StackOptions(registration="phase", drift="correct"))


@_marked
def test_stack_nlf_is_finite_and_positive(stack):
    assert stack.n_frames == 9
    assert stack.channels == ("R", "G", "B")
    for c in range(3):
        v = stack.valid[c]
        assert v.sum() >= 30
        s = stack.sigma[c][v]
        assert np.all(np.isfinite(s))
        assert np.all(s > 0)
        # ISO 3200 JPEG noise: a few DN, far above 8-bit rounding and below 30 DN.
        assert 1.0 / 255 < np.median(s) < 30.0 / 255
        assert np.all(stack.lower[c][v] <= s)
        assert np.all(s <= stack.upper[c][v])


@_marked
def test_registration_finds_the_one_pixel_shifts(stack):
    shifts = np.asarray(stack.corrections["shifts"], dtype=float)
    assert shifts.shape == (9, 2)
    whole = np.abs(np.rint(shifts))
    # Frames 6 to 8 moved by one pixel in rows and columns against frame 0; the others
    # by less than half a pixel.
    np.testing.assert_array_equal(whole[6:], np.ones((3, 2)))
    np.testing.assert_array_equal(whole[:6], np.zeros((6, 2)))


@_marked
def test_registration_lowers_the_stack_sigma(crops, stack):
    # A one-pixel misregistration adds scene texture to the temporal variance.
    raw = camnoise.measure_stack_nlf(
        crops, camnoise.StackOptions(registration="none", drift="correct"))
    ok = stack.valid & raw.valid
    ratio = raw.sigma[ok] / stack.sigma[ok]
    assert np.median(ratio) > 1.03


@_marked
def test_drift_is_measured_and_corrected(crops, stack):
    ratios = np.asarray(stack.corrections["drift_ratios"], dtype=float)
    assert ratios.shape == (9,)
    assert ratios[0] == 1.0
    # Independent measurement: ratio of each frame's mean to the first frame's, on
    # unclipped pixels of the registered region (frame brightness varies by up to 7 %).
    def mean_of(a):
        x = a[16:-16, 16:-16].astype(np.float64)
        return x[(x > 0) & (x < 255)].mean()

    m0 = mean_of(crops[0])
    direct = np.array([mean_of(c) / m0 for c in crops])
    np.testing.assert_allclose(ratios, direct, atol=0.01)
    assert np.max(np.abs(ratios - 1)) > 0.03
    corrected = set(stack.corrections["drift_corrected_frames"])
    assert {k for k in range(9) if abs(ratios[k] - 1) > 0.01} <= corrected


@_marked
def test_each_frame_compared_with_the_stack(crops, stack):
    curves = []
    for img in crops:
        est = camnoise.estimate_nlf(img, rng=0)
        cmp_ = camnoise.compare(est, stack)
        assert cmp_.pairs == (("R", "R"), ("G", "G"), ("B", "B"))
        assert np.all(cmp_.n_bins >= 8)
        assert np.all(np.isfinite(cmp_.rel_error))
        curves.append(est.sigma)
    # Nine frames of one camera and scene: the estimates agree with each other far
    # better than with the stack (the single-image error is a bias, not scatter).
    c = np.asarray(curves)
    spread = np.median(np.std(c, axis=0) / np.mean(c, axis=0))
    assert spread < 0.1


@_marked
def test_frame_band_against_the_stack(crops, stack):
    post = camnoise.sample_posterior(crops[0], rng=0,
                                     sampler=camnoise.PosteriorOptions(max_steps=1500))
    cmp_ = camnoise.compare(post, stack)
    assert cmp_.inside is not None
    assert cmp_.lower is not None
    assert cmp_.upper is not None
    assert np.all((cmp_.inside >= 0) & (cmp_.inside <= 1))
    m = cmp_.mask
    assert np.all(cmp_.lower[m] <= cmp_.upper[m])
    assert np.all(cmp_.lower[m] >= 1 / (255 * np.sqrt(12)))  # the 8-bit quantization floor
    # Measured (tools/results/burst-canon-s95.md, "Split-normal discrepancy"): 96 % of the
    # stack's bins inside this crop's 90 % band with κ = 3 (44.8 % with a symmetric
    # discrepancy, which left the frame's low reading outside; 0 % with the flat
    # inflation); the bar is 80 %.
    assert cmp_.summary["inside"] >= 0.8
    below = (cmp_.stack_sigma < cmp_.lower)[m]
    assert below.mean() <= 0.02


# Gaps met on the way (cheap synthetic inputs, no shared data).  A gap still open is a
# strict xfail, so that its fix turns it into a failure that asks to drop the marker.
def test_cli_stack_takes_registration(tmp_path, capsys):
    import cv2

    from camnoise import cli

    g = np.random.default_rng(0)
    scene = np.clip(0.5 + 0.2 * g.standard_normal((64, 64, 3)), 0, 1)
    paths = []
    for k in range(3):
        fr = np.clip(scene + 0.02 * g.standard_normal(scene.shape), 0, 1)
        p = tmp_path / f"f{k}.png"
        cv2.imwrite(str(p), np.rint(255 * fr).astype(np.uint8))
        paths.append(str(p))
    rc = cli.main(["stack", *paths, "--registration", "phase", "--drift", "measure",
                   "--no-write", "-q", "--json"])
    out, err = capsys.readouterr()
    assert rc == 0, err
    corrections = json.loads(out)["result"]["corrections"]
    assert corrections["registration"] == "phase"
    assert corrections["drift"] == "measure"
    assert corrections["drift_corrected_frames"] == []


def test_estimate_takes_what_read_image_returns(tmp_path):
    import cv2

    g = np.random.default_rng(1)
    img = np.clip(0.5 + 0.05 * g.standard_normal((96, 96, 3)), 0, 1)
    p = tmp_path / "img.png"
    cv2.imwrite(str(p), np.rint(255 * img).astype(np.uint8))
    est = camnoise.estimate_nlf(camnoise.read_image(str(p)), rng=0)
    assert est.sigma.shape == (3, 256)
