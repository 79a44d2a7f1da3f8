"""Drift (flicker) correction decided by statistics, at any level above black.

Each case measures the same noise twice: from a stable source and with each
frame's light scaled by a random flicker gain.  The corrected flicker stack
must give the stable source's variance (rescaled by the photon-transfer line
to the measured level, which differs by the mean flicker), per CFA plane.
"""

from __future__ import annotations

import numpy as np
import pytest
from lab.synthetic import RawCamera, flat_field_stack

from camnoise.stacks.stack import StackOptions, measure_stack_nlf

CAMERA = RawCamera(gain=(0.45, 0.5, 0.5, 0.55), read_noise=(3.0, 2.8, 2.8, 3.2))


def pooled(res):
    """Per plane: count-weighted variance over the populated bins."""
    ok = (res.count > 0) & np.isfinite(res.sigma)
    w = np.where(ok, res.count, 0)
    var = np.where(ok, res.sigma, 0.0) ** 2
    return (w * var).sum(1) / w.sum(1)


def level(frames):
    """Per plane: mean normalized level of a stack."""
    return np.mean([f.array.reshape(-1, f.array.shape[-1]).mean(0) for f in frames], axis=0)


def variance_error(mean, *, n_frames, plane_shape, flicker, seed, options=None):
    """Relative error of the flicker stack's variance against the stable source's."""
    rng = np.random.default_rng(seed)
    z = rng.standard_normal((n_frames, *plane_shape, 4))
    opts = options or StackOptions()
    stable = flat_field_stack(CAMERA, mean, n_frames=n_frames, plane_shape=plane_shape, z=z)
    flick = flat_field_stack(
        CAMERA, mean, n_frames=n_frames, plane_shape=plane_shape, z=z, flicker=flicker, rng=rng
    )
    res = measure_stack_nlf(flick, opts)
    a, b = CAMERA.line()
    x0, v0 = level(stable), pooled(measure_stack_nlf(stable, opts))
    x1, v1 = level(flick), pooled(res)
    # the same noise at the flicker stack's level: scale by the true line
    expect = v0 * (a * x1 + b) / (a * x0 + b)
    return v1 / expect - 1.0, res


@pytest.mark.parametrize("level", [0.003, 0.005, 0.01, 0.02])
def test_flicker_is_corrected_at_dark_levels(level):
    # 64x64 px per plane, 8 frames, 2 % flicker: variance within 2 % of the stable source
    for seed in (1, 2, 3):
        err, res = variance_error(level, n_frames=8, plane_shape=(64, 64), flicker=0.02, seed=seed)
        assert np.max(np.abs(err)) < 0.02, (level, seed, err)
        assert res.corrections["drift_corrected_frames"]


@pytest.mark.parametrize("level", [0.003, 0.01, 0.02])
def test_d7000_like_small_stack_within_3_percent(level):
    # 1024 px per plane, 6 frames, 2 % flicker
    for seed in (4, 5, 6):
        err, _res = variance_error(
            level, n_frames=6, plane_shape=(32, 32), flicker=0.02, seed=seed
        )
        assert np.max(np.abs(err)) < 0.03, (level, seed, err)


def test_without_correction_the_flicker_inflates_the_variance():
    # the same case with drift="measure" is what a skipped correction gives
    err, res = variance_error(
        0.01,
        n_frames=8,
        plane_shape=(64, 64),
        flicker=0.02,
        seed=1,
        options=StackOptions(drift="measure"),
    )
    assert np.min(err) > 0.05
    assert "drift_corrected_frames" in res.corrections
    assert res.corrections["drift_corrected_frames"] == []


def test_explicit_black_level_of_plain_arrays():
    # Float frames with a pedestal of 0.04 (black not subtracted).  With black_level the
    # ratios are those of the light (signal above black); without it they are diluted by
    # the pedestal to a fifth.  Either way the variance is right to 2 %.
    rng = np.random.default_rng(7)
    a, b = CAMERA.line()
    x0, n = 0.01, 8
    z = rng.standard_normal((n, 64, 64))
    gains = 1 + 0.02 * rng.standard_normal(n)
    sd = np.sqrt(a[1] * x0 * gains + b[1])
    frames = [0.04 + g * x0 + zk * s for g, zk, s in zip(gains, z, sd, strict=True)]
    stable = [0.04 + x0 + zk * np.sqrt(a[1] * x0 + b[1]) for zk in z]
    v0 = pooled(measure_stack_nlf(stable, StackOptions(drift="none")))[0]
    right = measure_stack_nlf(frames, StackOptions(black_level=0.04))
    diluted = measure_stack_nlf(frames, StackOptions())
    light = gains / gains[0]
    r = np.array(right.corrections["drift_ratios"])
    se = np.array(right.corrections["drift_ratio_stderr"])
    assert np.all(np.abs(r - light) <= 4 * se + 1e-12)
    rd = np.array(diluted.corrections["drift_ratios"])
    np.testing.assert_allclose(
        rd - 1, (light - 1) * x0 * gains[0] / (0.04 + x0 * gains[0]), atol=1e-3
    )
    assert right.corrections["drift_black_level"] == 0.04
    x1 = float(np.mean(gains)) * x0
    v1 = pooled(right)[0] / ((a[1] * x1 + b[1]) / (a[1] * x0 + b[1]))
    assert v1 / v0 == pytest.approx(1.0, abs=0.02)


def test_dark_frames_are_left_alone():
    # no signal above black: the ratio is undefined, nothing is corrected, and it is said
    frames = flat_field_stack(CAMERA, 0.0, n_frames=6, plane_shape=(32, 32), rng=8)
    res = measure_stack_nlf(frames, StackOptions(min_pixels_per_bin=10))
    assert res.corrections["drift_corrected_frames"] == []
    assert "no measurable signal above black" in res.corrections["drift_note"]


def test_stable_integer_stack_keeps_exact_sums():
    # no flicker: no frame is significant, the integer path is kept
    frames = flat_field_stack(CAMERA, 0.01, n_frames=8, plane_shape=(64, 64), rng=9)
    res = measure_stack_nlf(frames)
    assert res.corrections["drift_corrected_frames"] == []
    assert "accumulator_float_from_frame" not in res.corrections
