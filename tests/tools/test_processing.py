"""In-camera processing simulator: stack-measured truth against the analytic NLF, and
the direction and size of what processing does to the noise."""

from __future__ import annotations

import numpy as np
import pytest
from lab.processing import (
    QUANTIZATION_SIGMA,
    TYPICAL_COLOR_MATRIX,
    ProcessingPipeline,
    measure_processed_truth,
    noise_field_stats,
    render,
    render_with_mean,
)

from camnoise.errors import InvalidInputError
from camnoise.model.crf import as_crf
from camnoise.model.demosaic_truth import clipped_moments, demosaic_moments
from camnoise.nlf import bin_centers

CRF = "gamma2.2"
SS, SC = 0.05, 0.01


def _ramp(rows: int = 128, cols: int = 256, lo: float = 0.04, hi: float = 0.96) -> np.ndarray:
    """Grey horizontal ramp: every 32-bin of the mean gets ~1000 pixels, no texture."""
    r = np.linspace(lo, hi, cols)
    return np.repeat(np.repeat(r[None, :, None], rows, axis=0), 3, axis=2)


def _on_mean_abscissa(crf: str, ss: float, sc: float, demosaic: bool) -> np.ndarray:
    """Exact τ of shape (3, 256) binned by the noisy mean E f(clip(L + n)), as a stack sees it."""
    f = as_crf(crf)
    if demosaic:
        mean, var, _ = demosaic_moments(f, ss, sc, intensity=np.linspace(0.0, 1.0, 1025))
    else:
        L = f.inverse(np.linspace(0.0, 1.0, 4097))
        mean, var = clipped_moments(f, L, np.sqrt(L * ss * ss + sc * sc))
        mean, var = np.broadcast_to(mean, (3, mean.size)), np.broadcast_to(var, (3, var.size))
    order = [np.argsort(m, kind="stable") for m in mean]
    return np.stack([np.interp(bin_centers(), m[o], np.sqrt(v)[o])
                     for m, v, o in zip(mean, var, order, strict=True)])


def _expected(demosaic: bool, crf: str = CRF, ss: float = SS, sc: float = SC,
              n_bins: int = 32) -> np.ndarray:
    """Analytic σ per 32-bin: τ on the mean abscissa, variance-averaged, plus 8-bit rounding."""
    sigma = _on_mean_abscissa(crf, ss, sc, demosaic)
    var = np.square(sigma).reshape(3, n_bins, -1).mean(axis=2)
    return np.sqrt(var + QUANTIZATION_SIGMA**2)


# With bilinear demosaicing the comparison holds where f is locally linear over the
# noise (a linear response, or small noise); at σs = 0.05, σc = 0.01 on gamma 2.2 the
# darkest bins (I ≈ 0.12-0.28) still differ by 1-5 % (the ramp's gradient across a
# demosaic neighbourhood where f is steep is one candidate; not resolved).
@pytest.mark.parametrize(
    ("demosaic", "crf", "ss", "sc"),
    [(None, CRF, SS, SC), ("bilinear", "linear", SS, SC), ("bilinear", CRF, 0.02, 0.002)],
)
def test_unprocessed_truth_matches_true_nlf(demosaic, crf, ss, sc):
    p = ProcessingPipeline(crf=crf, sigma_s=ss, sigma_c=sc, demosaic=demosaic)
    n_frames = 16
    _, truth = measure_processed_truth(_ramp(), pipeline=p, n_frames=n_frames, rng=3)
    exp = _expected(demosaic is not None, crf, ss, sc)
    mid = slice(4, 28)  # away from the clipped ends the analytic NLF does not model
    meas = truth.sigma[:, mid]
    assert np.all(np.isfinite(meas))
    # Sampling error of a pooled σ: n pixels × (N − 1) degrees of freedom, divided by
    # the correlation of demosaiced noise between neighbouring pixels (about 3 pixels
    # share one mosaic sample's noise).
    n = truth.count[:, mid]
    corr = 3.0 if demosaic else 1.0
    se = np.sqrt(corr / (2.0 * n * (n_frames - 1)))
    rel = meas / exp[:, mid] - 1.0
    assert np.all(np.abs(rel) < 4 * se + 0.005), (rel.round(3), se.round(3))
    # Not trivially loose: the demosaic factor (0.75 for R) is far outside that error.
    if demosaic:
        nodem = _expected(False, crf, ss, sc)[:, mid]
        assert np.all(np.abs(meas / nodem - 1.0) > 0.15)


def _flat_sigma(p: ProcessingPipeline, level: float = 0.45) -> float:
    img = np.full((96, 96, 3), level)
    _, truth = measure_processed_truth(img, pipeline=p, n_frames=16, n_bins=32, rng=11)
    s = truth.sigma[np.isfinite(truth.sigma)]
    assert s.size >= 3  # every channel has its bin
    return float(np.median(s))


def test_denoising_and_jpeg_lower_flat_noise():
    base = ProcessingPipeline(crf=CRF, sigma_s=SS, sigma_c=SC)
    s0 = _flat_sigma(base)
    s_dn = _flat_sigma(ProcessingPipeline(crf=CRF, sigma_s=SS, sigma_c=SC, denoise=0.8))
    s_q = _flat_sigma(ProcessingPipeline(crf=CRF, sigma_s=SS, sigma_c=SC, jpeg_quality=75))
    s_q95 = _flat_sigma(ProcessingPipeline(crf=CRF, sigma_s=SS, sigma_c=SC, jpeg_quality=95))
    # Lee filter at strength 0.8 in a flat area keeps about (1 − 0.8) of the noise plus
    # what the local mean still holds: between a tenth and two thirds of it.
    assert 0.1 * s0 < s_dn < 0.66 * s0
    # JPEG removes high frequencies, more at low quality.
    assert s_q < 0.9 * s0
    assert s_q < s_q95 <= 1.02 * s0


def test_sharpening_raises_noise_on_texture_not_in_flat_areas():
    g = np.random.default_rng(5)
    tex = np.clip(0.45 + 0.15 * g.standard_normal((128, 128)), 0.05, 0.95)
    img = np.repeat(tex[:, :, None], 3, axis=2)
    kw = {"crf": CRF, "sigma_s": SS, "sigma_c": SC}
    _, t0 = measure_processed_truth(img, pipeline=ProcessingPipeline(**kw), rng=2)
    _, t1 = measure_processed_truth(img, pipeline=ProcessingPipeline(**kw, sharpen=1.5), rng=2)
    ok = np.isfinite(t0.sigma) & np.isfinite(t1.sigma)
    assert np.median(t1.sigma[ok] / t0.sigma[ok]) > 1.2
    s0 = _flat_sigma(ProcessingPipeline(**kw))
    s1 = _flat_sigma(ProcessingPipeline(**kw, sharpen=1.5))
    assert s1 < 1.2 * s0


def test_colour_matrix_raises_and_correlates_channel_noise():
    kw = {"crf": CRF, "sigma_s": SS, "sigma_c": SC}
    img = np.full((64, 64, 3), 0.45)
    a = render(img, pipeline=ProcessingPipeline(**kw), rng=4).astype(float)
    b = render(img, pipeline=ProcessingPipeline(**kw, color_matrix=TYPICAL_COLOR_MATRIX),
               rng=4).astype(float)
    ca = np.corrcoef(a.reshape(-1, 3).T)
    cb = np.corrcoef(b.reshape(-1, 3).T)
    # Negative off-diagonal terms anti-correlate R and G; the diagonal > 1 adds noise.
    assert cb[0, 1] < ca[0, 1] - 0.2
    assert b.std() > 1.1 * a.std()


@pytest.mark.parametrize("demosaic", ["bilinear", "ea", "vng"])
def test_demosaicers_keep_red_red(demosaic):
    img = np.zeros((32, 32, 3))
    img[:, :, 0] = 0.8
    img[:, :, 2] = 0.1
    out = render(img, pipeline=ProcessingPipeline(crf=CRF, sigma_s=0.0, sigma_c=0.0,
                                                  demosaic=demosaic), rng=0)
    inner = out[4:-4, 4:-4].reshape(-1, 3).mean(axis=0) / 255
    np.testing.assert_allclose(inner, [0.8, 0.0, 0.1], atol=0.02)


def test_deterministic_for_a_seed():
    p = ProcessingPipeline(crf=CRF, demosaic="ea", denoise=0.5, sharpen=0.5, jpeg_quality=85,
                           color_matrix=TYPICAL_COLOR_MATRIX, white_balance=(2.0, 1.0, 1.6))
    img = _ramp(48, 64)
    f1, t1 = measure_processed_truth(img, pipeline=p, n_frames=4, min_count=20, rng=9)
    f2, t2 = measure_processed_truth(img, pipeline=p, n_frames=4, min_count=20, rng=9)
    f3, _ = measure_processed_truth(img, pipeline=p, n_frames=4, min_count=20, rng=10)
    np.testing.assert_array_equal(f1, f2)
    np.testing.assert_array_equal(t1.sigma, t2.sigma)
    assert not np.array_equal(f1, f3)
    np.testing.assert_array_equal(render(img, pipeline=p, rng=9), f1)
    assert not t1.sigma.flags.writeable


@pytest.mark.parametrize(
    ("kw", "match"),
    [
        ({"demosaic": "ahd"}, "demosaic must be one of"),
        ({"jpeg_quality": 0}, "jpeg_quality"),
        ({"jpeg_quality": 90.0}, "jpeg_quality"),
        ({"denoise": 1.5}, "denoise"),
        ({"sharpen": -1}, "sharpen"),
        ({"sigma_s": -0.1}, "sigma_s"),
        ({"color_matrix": ((1, 0), (0, 1))}, "3x3"),
        ({"color_matrix": ((1, 0, 0), (1, 0, 0), (0, 0, 1))}, "invertible"),
        ({"white_balance": (0.5, 1, 1)}, "gains >= 1"),
        ({"crf": True}, "crf must be"),
        ({"denoiser": "bm3d"}, "denoiser must be one of"),
        ({"chroma_denoise": 2.0}, "chroma_denoise"),
        ({"tone_mapping": -0.1}, "tone_mapping"),
    ],
)
def test_bad_settings(kw, match):
    with pytest.raises(InvalidInputError, match=match):
        ProcessingPipeline(**kw)


def test_bad_inputs():
    p = ProcessingPipeline()
    with pytest.raises(InvalidInputError, match="RGB"):
        render(np.full((32, 32), 0.5), pipeline=p)
    with pytest.raises(InvalidInputError, match="ProcessingPipeline"):
        render(np.full((32, 32, 3), 0.5), pipeline={"denoise": 1})
    with pytest.raises(InvalidInputError, match="n_frames"):
        measure_processed_truth(np.full((32, 32, 3), 0.5), pipeline=p, n_frames=1)


def _patchwork(n: int = 128) -> np.ndarray:
    """Half flat grey, half fine texture at the same mean: flat/textured noise apart."""
    g = np.random.default_rng(11)
    img = np.full((n, n), 0.45)
    img[:, n // 2:] = np.clip(0.45 + 0.12 * g.standard_normal((n, n // 2)), 0.05, 0.95)
    return np.repeat(img[:, :, None], 3, axis=2)


@pytest.mark.parametrize("denoiser", ["lee", "nlm", "bilateral", "wavelet"])
def test_adaptive_denoisers_spare_texture(denoiser):
    # every denoiser leaves less noise in the flat half than in the textured half
    kw = {"crf": CRF, "sigma_s": SS, "sigma_c": SC}
    plain, m0 = render_with_mean(_patchwork(), pipeline=ProcessingPipeline(**kw), n_frames=6,
                                 rng=3)
    den, m1 = render_with_mean(_patchwork(), pipeline=ProcessingPipeline(
        **kw, denoise=1.0, denoiser=denoiser), n_frames=6, rng=3)
    s0 = noise_field_stats(plain / 255.0, m0, min_count=200)
    s1 = noise_field_stats(den / 255.0, m1, min_count=200)
    assert np.mean(s1["flat"]) < np.mean(s0["flat"]) - 0.03
    assert np.mean(s1["textured"]) > np.mean(s0["textured"]) + 0.03


def test_chroma_denoise_and_tone_mapping():
    kw = {"crf": CRF, "sigma_s": SS, "sigma_c": SC, "denoiser": "nlm"}
    img = np.full((64, 64, 3), 0.15)
    luma = render(img, pipeline=ProcessingPipeline(**kw, denoise=0.2, chroma_denoise=1.0), rng=1)
    rgb = render(img, pipeline=ProcessingPipeline(**kw, denoise=0.2), rng=1)
    chroma = lambda a: np.std(a.astype(float)[..., 0] - a.astype(float)[..., 1])  # noqa: E731
    assert chroma(luma) < 0.8 * chroma(rgb)
    # the shadow lift brightens a dark scene and its noise with it
    dark = render(img, pipeline=ProcessingPipeline(crf=CRF, sigma_s=SS, sigma_c=SC), rng=2)
    lift = render(img, pipeline=ProcessingPipeline(crf=CRF, sigma_s=SS, sigma_c=SC,
                                                   tone_mapping=0.8), rng=2)
    assert lift.mean() > 1.5 * dark.mean()
    assert lift.std() > 1.5 * dark.std()
