"""Numerical stress tests for the single-image estimator and the stack measurement (issue 8).

Every stress input of issue 8 is here: constant, saturated and black images; two
intensity levels; 1x1, 2x2 and 7x7 images; 1-bit and 16-bit data; EXR-like floats
outside [0, 1]; NaN/Inf; a clean image (σ -> 0) and very high noise (σ up to 0.3,
heavy clipping); single-bin supports; a segment with σ̂ = 0; one sample per bin; a
huge memory-mapped image.  Properties checked: never NaN, never negative σ, no
warnings (pytest runs with ``filterwarnings = error``), same seed same result,
invariance to 90° rotations and flips within the method's noise, a clear camnoise
error where no estimate is possible, and the optimizer's result satisfies the
constraints of the prior (τ >= 0, derivative bounds).

The synthetic scenes here do not use the camera simulator: they are tiles of
affine ramps plus Gaussian noise of a known, signal-dependent σ(I) = a + b·I, so
the true NLF is known in closed form wherever nothing clips.
"""

from __future__ import annotations

import os
import re
import subprocess
import sys
import textwrap
import warnings
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, assume, example, given, settings
from hypothesis import strategies as st

import camnoise
from camnoise.errors import (
    CamnoiseError,
    CamnoiseWarning,
    EstimationError,
    InvalidInputError,
    StackMismatchError,
)
from camnoise.nlf import N_BINS, NLF, StackNLF, bin_centers

REPO = Path(__file__).resolve().parent.parent
X = bin_centers()
# The property tests run the whole estimator or stack per example: a few examples each.
_FEW_SLOW_EXAMPLES = settings(max_examples=6, deadline=None,
                              suppress_health_check=[HealthCheck.too_slow])
_SEEDS = st.integers(0, 2**31 - 1)

# Noise used by the synthetic scenes: σ(I) = A + B·I (normalized units).
A_SIG, B_SIG = 0.01, 0.02


def true_sigma(intensity: np.ndarray) -> np.ndarray:
    return A_SIG + B_SIG * np.asarray(intensity)


# --------------------------------------------------------------------------- helpers
def scene(rng: np.random.Generator, rows: int = 240, cols: int = 320, channels: int = 3,
          tile: int = 40, lo: float = 0.05, hi: float = 0.95) -> np.ndarray:
    """Clean piecewise-affine scene: tiles with random levels and gentle ramps."""
    nr, nc = -(-rows // tile), -(-cols // tile)
    out = np.empty((nr * tile, nc * tile, channels))
    rr, cc = np.mgrid[0:tile, 0:tile] / tile - 0.5
    for i in range(nr):
        for j in range(nc):
            base = rng.uniform(lo, hi)
            gr, gc = rng.uniform(-0.03, 0.03, 2)
            for c in range(channels):
                lvl = np.clip(base + rng.uniform(-0.03, 0.03), lo, hi)
                out[i * tile:(i + 1) * tile, j * tile:(j + 1) * tile, c] = lvl + gr * rr + gc * cc
    return np.clip(out[:rows, :cols], 0.0, 1.0)


def noisy(clean: np.ndarray, rng: np.random.Generator, a: float = A_SIG,
          b: float = B_SIG) -> np.ndarray:
    return np.clip(clean + rng.standard_normal(clean.shape) * (a + b * clean), 0.0, 1.0)


def estimate(image, **kw) -> NLF:
    """``estimate_nlf`` with ``rng=0``; numpy/scipy warnings fail, CamnoiseWarning may pass.

    A :class:`CamnoiseWarning` (e.g. "solver did not converge") is the estimator telling
    the caller something; it is allowed here, but only if the result still satisfies the
    constraints (checked by :func:`check_nlf`).  Any other warning is a leak and fails.
    """
    rng = kw.pop("rng", 0)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        nlf = camnoise.estimate_nlf(image, rng=rng, options=camnoise.EstimateOptions(**kw))
    leaked = [w for w in caught if not issubclass(w.category, CamnoiseWarning)]
    assert not leaked, f"warnings leaked: {[str(w.message) for w in leaked]}"
    for w in caught:
        # A camnoise warning must point at the caller (this file), not inside camnoise.
        assert Path(w.filename).name == "test_stress.py", w.filename
    return nlf


_PRIOR = None


def _prior():
    global _PRIOR
    if _PRIOR is None:
        _PRIOR = camnoise.load_prior()
    return _PRIOR


# The processed-noise correction multiplies the MAP curve by exp(w·ρ(I)), ρ clipped to
# [-0.4, 0.7] and w in [0, 1] (camnoise.single.processed): a factor within [0.67, 2.01].
_RATIO_MIN, _RATIO_MAX = np.exp(-0.4), np.exp(0.7)


def map_curve(nlf: NLF) -> np.ndarray:
    """The MAP curve τ the optimizer returned (C, 256), before the processed-noise factor."""
    return nlf.fit.curves() if nlf.fit is not None else nlf.sigma


def check_nlf(nlf: NLF, n_channels: int, *, constraints: bool = True) -> None:
    """The invariants every returned NLF must satisfy.

    With ``constraints``: the MAP curve τ satisfies the optimizer's constraints, τ >= 0
    and the prior's bounds on the 1st/2nd differences (eqs. 11-13), within 1e-3 of the
    bound scale; the reported σ is τ times the processed-noise factor r(I) in
    [0.67, 2.01].  The bounds hold for τ, not for σ = r·τ: Δσ_k = r_{k+1}·Δτ_k + τ_k·Δr_k,
    so a factor r > 1 that varies with I moves the differences past the bounds (a 64×48
    grey tile scene reads its correlation area as processed noise, r = 1.07-1.72, and
    σ exceeds b_max by up to 4× the tolerance while τ meets every bound exactly).
    """
    assert isinstance(nlf, NLF)
    assert nlf.sigma.shape == (n_channels, N_BINS)
    assert nlf.valid.shape == (n_channels, N_BINS)
    assert nlf.valid.dtype == np.bool_
    assert np.all(np.isfinite(nlf.sigma)), "NaN/Inf in sigma"
    assert np.all(nlf.sigma >= 0), "negative sigma"
    np.testing.assert_allclose(nlf.intensity, X)
    if constraints:
        p = _prior()
        tau = map_curve(nlf)
        scale = float(np.max(np.abs(np.r_[p.b_min, p.b_max])))
        viol = np.asarray(p.bound_violation(tau))
        assert np.all(viol <= 1e-3 * scale + 1e-9), (
            f"constraints violated by {viol.max():.3g} (bound scale {scale:.3g}); "
            f"solver: {nlf.diagnostics.get('message')}"
        )
        pos = tau > 0
        ratio = nlf.sigma[pos] / tau[pos]
        inside = (ratio >= _RATIO_MIN * (1 - 1e-12)) & (ratio <= _RATIO_MAX * (1 + 1e-12))
        assert np.all(inside), (
            f"σ/τ outside the processed-noise factor's range: {ratio.min():.4g}-{ratio.max():.4g}"
        )


def error_or_flagged(image, **kw) -> NLF | None:
    """Either a clear camnoise error (returns None) or a finite NLF (returned)."""
    try:
        nlf = estimate(image, **kw)
    except (InvalidInputError, EstimationError) as exc:
        assert str(exc).strip(), "camnoise error without a message"  # noqa: PT017 (error or result)
        return None
    a = np.asarray(image)
    check_nlf(nlf, 1 if a.ndim == 2 else a.shape[2])
    return nlf


def rel_err_valid(nlf: NLF, truth: np.ndarray, lo: float = 0.1, hi: float = 0.9) -> float:
    """Mean relative error over valid bins within [lo, hi] (all channels)."""
    m = nlf.valid & ((X >= lo) & (X <= hi))[None, :]
    assert m.any(), "no valid bins to compare"
    t = np.broadcast_to(truth, nlf.sigma.shape)
    return float(np.mean(np.abs(nlf.sigma[m] - t[m]) / t[m]))


@pytest.fixture(scope="module")
def base_rgb() -> np.ndarray:
    """A 240x320 RGB scene with σ(I) = 0.01 + 0.02 I (seed fixed)."""
    rng = np.random.default_rng(8101)
    return noisy(scene(rng), rng)


@pytest.fixture(scope="module")
def base_nlf(base_rgb) -> NLF:
    return estimate(base_rgb)


# --------------------------------------------------------------------------- sanity
def test_base_scene_recovers_known_nlf(base_rgb, base_nlf):
    # Anchor for the stress tests: the unstressed scene is estimated well.
    check_nlf(base_nlf, 3)
    assert base_nlf.valid.sum() > 3 * 64
    assert rel_err_valid(base_nlf, true_sigma(X)) < 0.05  # measured 1.3 %


def test_input_not_modified(base_rgb):
    before = base_rgb.copy()
    estimate(base_rgb)
    np.testing.assert_array_equal(base_rgb, before)


# --------------------------------------------------------------------------- no estimate possible
@pytest.mark.parametrize("value", [0.0, 0.5, 1.0], ids=["black", "constant", "saturated"])
@pytest.mark.parametrize("dtype", [np.float64, np.uint8, np.uint16])
def test_constant_black_saturated_raise(value, dtype):
    img = np.full((64, 80, 3), value)
    if dtype is not np.float64:
        img = np.round(img * np.iinfo(dtype).max).astype(dtype)
    with pytest.raises((InvalidInputError, EstimationError), match=r"\w"):
        estimate(img)


def test_clipped_everywhere_raises():
    # Every pixel at 0 or 1 (noise so strong that nothing is left unclipped): no noise info.
    rng = np.random.default_rng(8102)
    img = (rng.random((64, 64, 3)) > 0.5).astype(np.float64)
    with pytest.raises(InvalidInputError, match="only 2 distinct levels per channel"):
        estimate(img)


@pytest.mark.parametrize("size", [1, 2])
def test_tiny_images_raise(size):
    img = np.full((size, size, 3), 0.5)
    img[0, 0, 0] = 0.4  # not constant: the error must be about the size
    with pytest.raises(InvalidInputError, match=r"(?i)small|size|pixels"):
        estimate(img)


def test_7x7_raises_too_small():
    rng = np.random.default_rng(8103)
    img = noisy(np.full((7, 7, 3), 0.5), rng)
    with pytest.raises(InvalidInputError, match=r"too small: 7x7 pixels.*at least 32x32"):
        estimate(img)


@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
def test_nan_inf_raise(base_rgb, bad):
    img = base_rgb.copy()
    img[10, 12, 1] = bad
    with pytest.raises(InvalidInputError, match=r"NaN|Inf"):
        estimate(img)


def test_wrong_shape_raises():
    with pytest.raises(InvalidInputError, match="shape"):
        estimate(np.zeros((8, 8, 4)))
    with pytest.raises(InvalidInputError, match="shape"):
        estimate(np.zeros(64))


# --------------------------------------------------------------------------- dtypes and ranges
def test_uint16_matches_float(base_rgb):
    # 16-bit quantization adds σ = 2^-16/√12 ≈ 4e-6: negligible, the estimates must agree.
    f = estimate(base_rgb)
    u = estimate(np.round(base_rgb * 65535).astype(np.uint16))
    check_nlf(u, 3)
    both = f.valid & u.valid
    assert both.sum() > 0.9 * f.valid.sum()
    np.testing.assert_allclose(u.sigma[both], f.sigma[both], rtol=1e-3)  # measured 1e-5


def test_uint8_close_to_float(base_rgb):
    # 8-bit quantization adds σ_q = 1/255/√12 ≈ 0.00113 in quadrature.
    f = estimate(base_rgb)
    u = estimate(np.round(base_rgb * 255).astype(np.uint8))
    check_nlf(u, 3)
    both = f.valid & u.valid
    expect = np.sqrt(f.sigma**2 + (1 / 255) ** 2 / 12)
    # measured 0.2 %
    assert np.median(np.abs(u.sigma[both] - expect[both]) / expect[both]) < 0.02


def test_one_bit_bool_image_raises():
    # A 1-bit image has only two levels: no noise information, said as such.
    rng = np.random.default_rng(8104)
    img = noisy(scene(rng, 96, 96), rng, a=0.3, b=0.0) > 0.5
    with pytest.raises(InvalidInputError, match="only 2 distinct levels"):
        estimate(img)


@pytest.mark.parametrize("offset", [1.5, -0.25], ids=["above-1", "below-0"])
def test_exr_like_out_of_range(base_rgb, offset):
    # EXR-like floats outside [0, 1]: rejected, naming the range and the fix.
    img = base_rgb + offset if offset < 0 else base_rgb * offset
    with pytest.raises(InvalidInputError, match=r"expected \[0, 1\].*scale or clip first"):
        estimate(img)


def test_grayscale_2d_and_single_channel(base_rgb):
    g = base_rgb[:, :, 1]
    a = estimate(g)
    b = estimate(g[:, :, None])
    check_nlf(a, 1)
    check_nlf(b, 1)
    np.testing.assert_allclose(a.sigma, b.sigma)
    assert rel_err_valid(a, true_sigma(X)) < 0.06  # measured 1.7 %


def test_identical_channels_estimated_once(base_rgb):
    # RGB with identical channels: the same curve in every channel, equal to the grey estimate.
    g = base_rgb[:, :, 1]
    rgb = estimate(np.repeat(g[:, :, None], 3, axis=2))
    grey = estimate(g)
    check_nlf(rgb, 3)
    for c in range(3):
        np.testing.assert_allclose(rgb.sigma[c], grey.sigma[0], rtol=1e-6, atol=1e-9)
        np.testing.assert_array_equal(rgb.valid[c], grey.valid[0])
    # Estimated once: one channel's worth of samples, not three.
    assert rgb.samples is not None
    assert grey.samples is not None
    assert len(rgb.samples) == len(grey.samples)


def test_posterior_not_sampled_unless_asked():
    # estimate_nlf must not run (or even import) the emcee sampler.
    code = textwrap.dedent(
        """
        import sys, numpy as np
        from camnoise import estimate_nlf
        rng = np.random.default_rng(1)
        img = np.clip(0.5 + 0.3 * np.linspace(-1, 1, 128)[None, :] * np.ones((96, 1))
                      + 0.02 * rng.standard_normal((96, 128)), 0, 1)
        estimate_nlf(img, rng=0)
        print("emcee" in sys.modules, "camnoise.single.posterior" in sys.modules)
        """
    )
    env = dict(os.environ, PYTHONPATH=str(REPO), OMP_NUM_THREADS="1")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         env=env, timeout=120, check=False)
    assert out.returncode == 0, out.stderr[-2000:]
    assert out.stdout.split() == ["False", "False"]


# --------------------------------------------------------------------------- degenerate supports
def test_two_levels_noise_free():
    # Two flat levels, no noise: σ̂ = 0 in every segment.  A clear error, or a curve that
    # says ~0 noise (or flags the bins invalid) at the two levels -- never NaN, never a warning.
    img = np.full((96, 128, 3), 0.25)
    img[:, 64:] = 0.75
    nlf = error_or_flagged(img)
    if nlf is not None:
        for lvl in (0.25, 0.75):
            k = int(lvl * N_BINS)
            assert not nlf.valid[:, k].any() or np.all(nlf.sigma[nlf.valid[:, k], k] < 0.01)


def test_two_levels_noisy():
    rng = np.random.default_rng(8105)
    img = np.full((128, 128, 3), 0.3)
    img[:, 64:] = 0.7
    nlf = error_or_flagged(noisy(img, rng))
    if nlf is not None:
        for lvl in (0.3, 0.7):
            k = int(lvl * N_BINS)
            if nlf.valid[:, k].any():
                s = nlf.sigma[nlf.valid[:, k], k]
                np.testing.assert_allclose(s, true_sigma(lvl), rtol=0.1)  # measured 1-2 %


def test_single_bin_support():
    # All segment means fall in one or two bins; the prior carries the rest of the curve.
    rng = np.random.default_rng(8106)
    img = np.clip(0.501 + rng.standard_normal((160, 160, 3)) * 0.02, 0, 1)
    nlf = error_or_flagged(img)
    if nlf is not None:
        # at most two envelope bins (the data straddle one bin edge), in grid bins
        two_bins = 2 * round(256 / nlf.fit.envelope.n_bins)
        assert nlf.valid.sum(axis=1).max() <= two_bins, "valid far beyond the data's support"
        k = int(0.501 * N_BINS)
        if nlf.valid[:, k].any():
            np.testing.assert_allclose(nlf.sigma[nlf.valid[:, k], k], 0.02, rtol=0.1)


def test_segment_with_zero_sigma():
    # A noise-free flat region (σ̂ = 0 exactly) next to a noisy ramp: no division by zero,
    # and the noisy range is still estimated.
    rng = np.random.default_rng(8107)
    clean = scene(rng, 192, 256, lo=0.4, hi=0.9)
    img = noisy(clean, rng)
    img[:, :96] = 0.2
    nlf = estimate(img)
    check_nlf(nlf, 3)
    assert rel_err_valid(nlf, true_sigma(X), lo=0.45, hi=0.85) < 0.06  # measured 1.5 %


@pytest.mark.parametrize("frac", [0.3, 0.6])
def test_flat_padding_inside_noisy_range(frac):
    # A noise-free flat border (padding, letterbox in grey, an overlay) at an intensity the
    # noisy part also covers.  Blocks straddling the border are half flat: their σ̂ is
    # ~σ/√2, below the true noise, so they must not set the lower envelope; and a
    # majority of flat blocks must not make the image "noise-free" when the rest is noisy.
    rng = np.random.default_rng(8131)
    img = noisy(scene(rng, 240, 320, lo=0.3, hi=0.9), rng)
    img[:, : int(frac * 320)] = 0.5
    nlf = estimate(img)
    check_nlf(nlf, 3)
    # measured without the border: 0.5 %
    assert rel_err_valid(nlf, true_sigma(X), lo=0.35, hi=0.85) < 0.1


def test_clean_image_sigma_to_zero():
    # σ -> 0: a clean float scene.  The estimate must be small (no noise floor invented),
    # finite and non-negative; the prior's positivity constraint must hold.
    rng = np.random.default_rng(8108)
    nlf = error_or_flagged(scene(rng))
    if nlf is not None and nlf.valid.any():
        assert np.median(nlf.sigma[nlf.valid]) < 0.005


def test_clean_image_8bit_quantization_only():
    rng = np.random.default_rng(8109)
    img = np.round(scene(rng) * 255).astype(np.uint8)
    nlf = error_or_flagged(img)
    if nlf is not None and nlf.valid.any():
        # Quantization noise alone is 1/255/√12 ≈ 0.0011.
        assert np.median(nlf.sigma[nlf.valid]) < 0.003  # measured 0.0008


@pytest.mark.parametrize("sig", [0.1, 0.2, 0.3])
def test_very_high_noise_heavy_clipping(sig):
    # σ up to 0.3 on [0, 1] data: heavy clipping at both ends.  Up to σ = 0.2 an estimate
    # must come back (mid-tones are measurable); at 0.3 a clear error is acceptable.
    rng = np.random.default_rng(8110)
    img = noisy(scene(rng), rng, a=sig, b=0.0)
    nlf = error_or_flagged(img) if sig > 0.2 else estimate(img)
    if nlf is None:
        return
    check_nlf(nlf, 3)
    # Heavy clipping leaves one or two blocks per envelope bin: bins that are not
    # "valid" (measured by >= 3 blocks) but hold the points the curve rests on.
    held = nlf.fit.envelope.support(3)
    mid = held & ((X > 0.3) & (X < 0.7))[None, :]
    assert mid.any()
    # Clipping only lowers the observed σ (measured: 0.0997 at σ = 0.1, 0.188 at 0.2).
    med = float(np.median(nlf.sigma[mid]))
    assert 0.75 * sig < med < 1.15 * sig


def fit_samples(samples) -> np.ndarray:
    """The estimator's MAP on given samples (no segmentation): curves (C, 256).

    Uses the public pieces of :mod:`camnoise.single`: ``lower_envelope`` then
    ``build_problem`` and ``MAPProblem.solve``; checks the solution is feasible.
    """
    from camnoise.single.envelope import lower_envelope
    from camnoise.single.problem import build_problem

    with warnings.catch_warnings():
        warnings.simplefilter("error")
        env = lower_envelope(samples)
        if env.sigma.size == 0:
            msg = "no envelope points"
            raise EstimationError(msg)
        prob = build_problem(env, len(samples.channels), prior=_prior())
        sol = prob.solve()
    tau = prob.curves(sol["x"])
    assert np.all(np.isfinite(tau))
    assert sol["max_violation"] <= 1e-6, sol
    return np.maximum(tau, 0.0)


def test_one_sample_per_bin():
    # One sample in every envelope bin (1/64 wide), σ̂ on the true curve: the MAP
    # recovers the curve.
    from camnoise.nlf import NoiseSamples

    xs = (np.arange(64) + 0.5) / 64
    s = NoiseSamples(
        intensity=xs, sigma=true_sigma(xs), count=np.full(xs.size, 400.0),
        channel=np.zeros(xs.size, dtype=np.int64), k_eff=np.full(xs.size, 100.0),
        channels=("Y",), image_shape=(256, 256),
    )
    tau = fit_samples(s)
    rel = np.abs(tau[0] - true_sigma(X)) / true_sigma(X)
    assert np.mean(rel[(X > 0.05) & (X < 0.95)]) < 0.1


def test_samples_with_zero_sigma_in_single_bin():
    # A σ̂ = 0 sample (a perfectly flat segment) among samples that all share one bin:
    # no division by zero, no warning, a finite feasible curve through the data.
    from camnoise.nlf import NoiseSamples

    n = 12
    s = NoiseSamples(
        intensity=np.full(n, 0.5), sigma=np.r_[0.0, np.full(n - 1, 0.02)],
        count=np.full(n, 300.0), channel=np.zeros(n, dtype=np.int64),
        k_eff=np.full(n, 80.0), channels=("Y",), image_shape=(64, 64),
    )
    tau = fit_samples(s)
    assert abs(np.interp(0.5, X, tau[0]) - 0.02) < 0.005


def test_samples_all_zero_sigma():
    from camnoise.nlf import NoiseSamples

    n = 5
    s = NoiseSamples(
        intensity=np.linspace(0.2, 0.8, n), sigma=np.zeros(n), count=np.full(n, 300.0),
        channel=np.zeros(n, dtype=np.int64), k_eff=np.full(n, 80.0), channels=("Y",),
    )
    with pytest.raises(EstimationError):
        fit_samples(s)


def test_empty_samples_envelope():
    # lower_envelope of no samples at all is an empty envelope, not an IndexError.
    from camnoise.nlf import NoiseSamples
    from camnoise.single.envelope import lower_envelope

    e = np.zeros(0)
    s = NoiseSamples(e, e, e, np.zeros(0, dtype=np.int64), e, channels=("Y",))
    env = lower_envelope(s)
    assert env.sigma.size == 0


# --------------------------------------------------------------------------- properties
def test_same_seed_same_result(base_rgb):
    a = estimate(base_rgb, rng=123)
    b = estimate(base_rgb, rng=123)
    np.testing.assert_array_equal(a.sigma, b.sigma)
    np.testing.assert_array_equal(a.valid, b.valid)


@pytest.mark.parametrize(
    "op",
    [lambda a: np.rot90(a, 1), lambda a: np.rot90(a, 2), np.fliplr, np.flipud],
    ids=["rot90", "rot180", "fliplr", "flipud"],
)
def test_rotation_flip_invariance(base_rgb, base_nlf, op):
    # A rotated/flipped image puts the blocks on a different grid, so the estimate may
    # differ like another noise realization would.  Measured on this scene: seed-to-seed
    # relative std 0.57 % per bin, rotation/flip mean |diff| 0.5-0.7 % (max 2.1 %).
    # Tolerance: mean relative difference <= 3 % and max <= 10 % over the bins both call
    # valid in (0.1, 0.9).
    t = estimate(np.ascontiguousarray(op(base_rgb)))
    check_nlf(t, 3)
    both = base_nlf.valid & t.valid & ((X > 0.1) & (X < 0.9))[None, :]
    assert both.sum() > 0.7 * (base_nlf.valid & ((X > 0.1) & (X < 0.9))[None, :]).sum()
    d = np.abs(t.sigma[both] - base_nlf.sigma[both]) / base_nlf.sigma[both]
    assert float(d.mean()) < 0.03
    assert float(d.max()) < 0.10


@_FEW_SLOW_EXAMPLES
@given(
    seed=_SEEDS,
    rows=st.integers(48, 160),
    cols=st.integers(48, 160),
    channels=st.sampled_from([1, 3]),
    a=st.floats(0.0, 0.08),
    b=st.floats(0.0, 0.08),
    dtype=st.sampled_from(["f8", "f4", "u1", "u2"]),
)
# Found by Hypothesis: 64×48 grey, σ = 0.0625·I; σ broke the prior's bounds (3.8e-5 and
# 1.2e-4 against 2.8e-5) through the processed-noise factor, while τ met them (check_nlf).
@example(seed=7, rows=64, cols=48, channels=1, a=0.0, b=0.0625, dtype="u1")
@example(seed=27, rows=64, cols=48, channels=1, a=0.0, b=0.0625, dtype="f4")
def test_property_finite_nonnegative_deterministic(seed, rows, cols, channels, a, b, dtype):
    rng = np.random.default_rng(seed)
    img = noisy(scene(rng, rows, cols, channels, tile=24), rng, a=a, b=b)
    if dtype.startswith("u"):
        mx = np.iinfo(np.dtype(dtype)).max
        img = np.round(img * mx).astype(dtype)
    else:
        img = img.astype(dtype)
    if channels == 1 and seed % 2:
        img = img[:, :, 0]
    nlf = error_or_flagged(img, rng=seed)
    if nlf is not None:
        again = estimate(img, rng=seed)
        np.testing.assert_array_equal(nlf.sigma, again.sigma)


# --------------------------------------------------------------------------- constraints
def test_result_satisfies_prior_constraints(base_rgb, base_nlf):
    # Explicitly, for RGB and grey input (check_nlf does it for every result above).
    p = _prior()
    for nlf in (base_nlf, estimate(base_rgb[:, :, 1])):
        assert nlf.diagnostics.get("max_violation", 0.0) <= 1e-6
        for c in range(nlf.n_channels):
            tau = map_curve(nlf)[c]
            assert np.all(tau >= 0)
            d1, d2 = np.diff(tau), np.diff(tau, 2)
            tol = 1e-6
            assert np.all(d1 >= p.b_min - tol)
            assert np.all(d1 <= p.b_max + tol)
            assert np.all(d2 >= p.h_min - tol)
            assert np.all(d2 <= p.h_max + tol)


@pytest.mark.parametrize("max_pixels", [40_000, 80_000, 120_000, 160_000])
def test_max_pixels_near_image_size(max_pixels):
    # A 321x481 image holds 2 tiles of 192x192: asking for 1, 2 or more tiles' worth of
    # pixels must work (examining a subset or the whole image), never crash.
    rng = np.random.default_rng(8113)
    img = noisy(scene(rng, 321, 481), rng)
    nlf = estimate(img, max_pixels=max_pixels)
    check_nlf(nlf, 3)
    assert rel_err_valid(nlf, true_sigma(X)) < 0.1


@_FEW_SLOW_EXAMPLES
@given(
    seed=_SEEDS,
    rows=st.integers(192, 420),
    cols=st.integers(192, 420),
    frac=st.floats(0.0, 1.2),
    dtype=st.sampled_from(["f8", "u1"]),
)
def test_property_max_pixels_any_budget(seed, rows, cols, frac, dtype):
    # Any pixel budget from one tile to beyond the image: a finite, feasible result that
    # is reproducible for the seed.
    rng = np.random.default_rng(seed)
    img = noisy(scene(rng, rows, cols, tile=32), rng)
    if dtype == "u1":
        img = np.round(img * 255).astype(np.uint8)
    budget = max(192 * 192, int(frac * rows * cols))
    nlf = estimate(img, max_pixels=budget, rng=seed)
    check_nlf(nlf, 3)
    again = estimate(img, max_pixels=budget, rng=seed)
    np.testing.assert_array_equal(nlf.sigma, again.sigma)


# --------------------------------------------------------------------------- huge images
_HUGE_SCRIPT = textwrap.dedent(
    """
    import resource, sys, time
    import numpy as np
    path, rows, cols = sys.argv[1], int(sys.argv[2]), int(sys.argv[3])
    from camnoise import estimate_nlf
    img = np.memmap(path, dtype=np.uint8, mode="r", shape=(rows, cols, 3))
    before = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    t = time.perf_counter()
    nlf = estimate_nlf(img, rng=0)
    dt = time.perf_counter() - t
    after = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    ok = bool(np.isfinite(nlf.sigma).all() and (nlf.sigma >= 0).all())
    print((after - before) / 1024.0, dt, ok, int(nlf.valid.sum()))
    """
)


@pytest.mark.slow
def test_huge_memmap_image_not_copied_whole(tmp_path):
    # 8000x6000 RGB uint8 memmap (144 MB).  A float64 copy would be 1152 MB and a float32
    # copy 576 MB: the peak RSS growth must stay below 450 MB (it may touch every page of
    # the 144 MB file, plus working memory).
    rows, cols = 8000, 6000
    path = tmp_path / "huge.u8"
    mm = np.memmap(path, dtype=np.uint8, mode="w+", shape=(rows, cols, 3))
    rng = np.random.default_rng(8112)
    tile = noisy(scene(rng, 500, 600), rng)
    tile8 = np.round(tile * 255).astype(np.uint8)
    for i in range(0, rows, 500):
        for j in range(0, cols, 600):
            mm[i:i + 500, j:j + 600] = tile8
    mm.flush()
    del mm
    env = dict(os.environ, PYTHONPATH=str(REPO), OMP_NUM_THREADS="1")
    out = subprocess.run(
        [sys.executable, "-c", _HUGE_SCRIPT, str(path), str(rows), str(cols)],
        capture_output=True, text=True, env=env, timeout=600, check=False,
    )
    assert out.returncode == 0, out.stderr[-2000:]
    grow_mb, _dt, ok, n_valid = out.stdout.split()
    assert ok == "True"
    assert int(n_valid) > 0
    assert float(grow_mb) < 450, f"peak RSS grew by {grow_mb} MB"


# --------------------------------------------------------------------------- stacks
def stack(frames, **options) -> StackNLF:
    return camnoise.measure_stack_nlf(frames, camnoise.StackOptions(**options))


def check_stack(s: StackNLF, n_channels: int) -> None:
    assert isinstance(s, StackNLF)
    assert s.sigma.shape == (n_channels, N_BINS)
    v = s.valid
    assert np.all(np.isfinite(s.sigma[v]))
    assert np.all(s.sigma[v] >= 0)
    assert np.all(np.isfinite(s.lower[v]))
    assert np.all(np.isfinite(s.upper[v]))
    assert np.all(s.lower[v] <= s.sigma[v] + 1e-12)
    assert np.all(s.sigma[v] <= s.upper[v] + 1e-12)
    nlf = s.to_nlf()
    assert np.all(np.isfinite(nlf.sigma))
    assert np.all(nlf.sigma >= 0)


@pytest.fixture(scope="module")
def stack_scene() -> np.ndarray:
    rng = np.random.default_rng(8120)
    return scene(rng, 128, 160, lo=0.1, hi=0.9)


def _frames(clean, n, seed):
    rng = np.random.default_rng(seed)
    return [noisy(clean, rng) for _ in range(n)]


def test_stack_two_frames(stack_scene):
    s = stack(_frames(stack_scene, 2, 8121))
    check_stack(s, 3)
    assert s.n_frames == 2
    m = s.valid & ((X > 0.15) & (X < 0.85))[None, :]
    assert m.any()
    t = np.broadcast_to(true_sigma(X), s.sigma.shape)
    assert np.median(np.abs(s.sigma[m] - t[m]) / t[m]) < 0.15


def test_stack_one_frame_raises(stack_scene):
    with pytest.raises(InvalidInputError, match=r"(?i)frame|2"):
        stack(_frames(stack_scene, 1, 8122))


def test_stack_identical_frames_are_refused(stack_scene):
    # Identical (non-constant) frames: the same frame given more than once, an error
    # naming both; σ would read zero.
    frames = [stack_scene.copy() for _ in range(3)]
    with pytest.raises(StackMismatchError, match=r"frame 1 .*frame 0"):
        stack(frames)


def test_stack_flat_constant_frames():
    frames = [np.full((32, 32, 3), 0.5) for _ in range(4)]
    with pytest.warns(CamnoiseWarning, match="identical"):
        s = stack(frames, min_pixels_per_bin=10)
    check_stack(s, 3)
    assert s.valid.any()


@pytest.mark.parametrize("bad", [np.nan, np.inf])
def test_stack_nonfinite_pixel_excluded(stack_scene, bad):
    # EXR-like frames may hold NaN/Inf: the stack excludes those pixels and says so
    # (or refuses with a clear error); never NaN in valid bins.
    frames = _frames(stack_scene, 3, 8123)
    frames[1][5, 5, 0] = bad
    try:
        s = stack(frames)
    except CamnoiseError as exc:
        assert re.search(r"NaN|Inf|finite", str(exc))  # noqa: PT017 (error or result)
        return
    check_stack(s, 3)
    assert s.corrections.get("clipped_or_nonfinite_pixels", 0) >= 1
    ref = stack(_frames(stack_scene, 3, 8123))
    both = s.valid & ref.valid
    np.testing.assert_allclose(s.sigma[both], ref.sigma[both], rtol=0.02)


def test_stack_all_nan_frame():
    rng = np.random.default_rng(8127)
    frames = _frames(scene(rng, 64, 64), 3, 8128)
    frames[2][:] = np.nan
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        try:
            s = stack(frames)
        except CamnoiseError as exc:
            assert str(exc).strip()  # noqa: PT017 (error or result)
            return
    assert all(issubclass(w.category, CamnoiseWarning) for w in caught)
    check_stack(s, 3)
    assert not s.valid.any()


def test_stack_mismatched_frames_raise(stack_scene):

    frames = _frames(stack_scene, 3, 8124)
    with pytest.raises(StackMismatchError, match=r"(?i)shape|size"):
        stack([frames[0], frames[1][:-1], frames[2]])
    with pytest.raises(StackMismatchError, match=r"(?i)channel|shape"):
        stack([frames[0], frames[1][:, :, 0], frames[2]])
    f8 = np.round(frames[1] * 255).astype(np.uint8)
    with pytest.raises(StackMismatchError, match=r"(?i)dtype|bit|depth"):
        stack([frames[0], f8, frames[2]])


@_FEW_SLOW_EXAMPLES
@given(
    seed=_SEEDS,
    n=st.integers(2, 6),
    rows=st.integers(16, 96),
    cols=st.integers(16, 96),
    channels=st.sampled_from([1, 3]),
    a=st.floats(0.0, 0.05),
    b=st.floats(0.0, 0.05),
    dtype=st.sampled_from(["f8", "u1", "u2"]),
)
def test_stack_property_finite_ordered(seed, n, rows, cols, channels, a, b, dtype):
    assume(a + b >= 1e-3)  # noise-free frames are copies of one another (refused above)
    rng = np.random.default_rng(seed)
    clean = scene(rng, rows, cols, channels, tile=16)
    frames = [noisy(clean, rng, a=a, b=b) for _ in range(n)]
    if dtype != "f8":
        mx = np.iinfo(np.dtype(dtype)).max
        frames = [np.round(f * mx).astype(dtype) for f in frames]
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        s = stack(frames, min_pixels_per_bin=10)
    assert all(issubclass(w.category, CamnoiseWarning) for w in caught), [
        str(w.message) for w in caught
    ]
    check_stack(s, channels)
    assert s.n_frames == n


def test_stack_same_seed_same_result(stack_scene):
    frames = _frames(stack_scene, 4, 8125)
    a = stack(frames)
    b = stack(frames)
    np.testing.assert_array_equal(a.sigma[a.valid], b.sigma[b.valid])


def test_stack_frames_not_modified(stack_scene):
    frames = _frames(stack_scene, 3, 8126)
    copies = [f.copy() for f in frames]
    stack(frames)
    for f, c in zip(frames, copies, strict=True):
        np.testing.assert_array_equal(f, c)


def test_stack_stops_early_when_intervals_are_narrow(stack_scene):
    # "A stack of N frames stops early when the confidence intervals are already below
    # the requested width": 40 frames offered, a loose width asked for.
    consumed = []

    def frames():
        rng = np.random.default_rng(8129)
        for i in range(40):
            consumed.append(i)
            yield noisy(stack_scene, rng)

    s = stack(frames(), stop_relative_width=0.5, stop_check_every=2)
    check_stack(s, 3)
    assert s.n_frames < 40
    assert len(consumed) < 40
    assert s.corrections.get("stopped_early")
    w = (s.upper - s.lower)[s.valid] / s.sigma[s.valid]
    assert float(w.max()) <= 0.5
    full = stack([noisy(stack_scene, np.random.default_rng(i)) for i in range(4)])
    assert full.n_frames == 4


# --------------------------------------------------------------------------- posterior
def posterior(x, **kw):
    rng = kw.pop("rng", 7)
    kw.setdefault("max_steps", 300)
    kw.setdefault("max_seconds", 120.0)  # the step budget decides: deterministic
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        out = camnoise.sample_posterior(x, rng=rng, sampler=camnoise.PosteriorOptions(**kw))
    leaked = [w for w in caught if not issubclass(w.category, CamnoiseWarning)]
    assert not leaked, f"warnings leaked: {[str(w.message) for w in leaked]}"
    return out


def check_posterior(p, n_channels):
    for a in (p.median, p.lower, p.upper):
        assert a.shape == (n_channels, N_BINS)
        assert np.all(np.isfinite(a))
        assert np.all(a >= 0)
    assert np.all(p.lower <= p.median + 1e-12)
    assert np.all(p.median <= p.upper + 1e-12)


def test_posterior_finite_ordered_deterministic(base_rgb):
    img = base_rgb[:96, :128, 1]
    a = posterior(img, max_steps=100)
    check_posterior(a, 1)
    b = posterior(img, max_steps=100)
    np.testing.assert_array_equal(a.median, b.median)
    np.testing.assert_array_equal(a.upper, b.upper)


def test_posterior_single_bin_support():
    rng = np.random.default_rng(8130)
    img = np.clip(0.501 + rng.standard_normal((96, 96)) * 0.02, 0, 1)
    p = posterior(img)
    check_posterior(p, 1)
    k = int(0.501 * N_BINS)
    assert p.lower[0, k] <= 0.02 * 1.1
    assert p.upper[0, k] >= 0.02 * 0.9


@pytest.mark.parametrize("bad", [np.nan, np.inf])
def test_posterior_nan_raises(base_rgb, bad):
    img = base_rgb[:64, :64].copy()
    img[3, 3, 0] = bad
    with pytest.raises(InvalidInputError, match=r"NaN|Inf"):
        posterior(img)


def test_posterior_constant_raises():
    with pytest.raises(InvalidInputError, match="constant"):
        posterior(np.full((64, 64, 3), 0.5))
