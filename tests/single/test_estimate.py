import dataclasses
import warnings

import numpy as np
import pytest

from camnoise import NLF, estimate_nlf
from camnoise.errors import EstimationError, InvalidInputError
from camnoise.io import read_image
from camnoise.nlf import NoiseSamples
from camnoise.single.envelope import lower_envelope, update_envelope
from camnoise.single.options import RGB_SIMILARITY, EstimateOptions


def smooth_scene(rows=256, cols=384, channels=3, seed=7):
    """A texture-free scene: broad smooth colour gradients spanning most of [0, 1]."""
    r = np.linspace(0, 1, rows)[:, None]
    c = np.linspace(0, 1, cols)[None, :]
    base = [0.05 + 0.9 * (0.5 + 0.5 * np.sin(2.2 * c + 1.3 * r + k)) for k in (0.0, 0.7, 1.4)]
    img = np.stack(base[:channels], axis=-1)
    return img


@pytest.fixture(scope="module")
def camera_case():
    from camnoise.model.simulate import simulate_noise, true_nlf

    clean = smooth_scene()
    noisy = simulate_noise(clean, crf=59, sigma_s=0.10, sigma_c=0.04, demosaic=True,
                           quantize=8, rng=11)
    img = np.round(noisy * 255).astype(np.uint8)
    return img, true_nlf(59, 0.10, 0.04, demosaic=True)


def test_recovers_simulated_camera(camera_case):
    img, truth = camera_case
    est = estimate_nlf(img)
    assert isinstance(est, NLF)
    assert est.sigma.shape == (3, 256)
    assert est.channels == ("R", "G", "B")
    d = est.sigma - truth.sigma
    rms = np.sqrt(np.mean(d**2, axis=1))
    # texture-free scene: within 0.008 RMS over all 256 bins (σ peaks near 0.11),
    # and a median 10 % where the samples support the curve (the default envelope
    # assumes few blocks are smooth, so it sits low on a texture-free scene)
    assert rms.max() < 0.008, rms
    rel = np.abs(d[est.valid]) / truth.sigma[est.valid]
    assert np.median(rel) < 0.10
    assert rel.max() < 0.3
    assert est.valid.mean() > 0.6
    assert est.diagnostics["success"]
    assert est.diagnostics["max_violation"] < 1e-8


def test_white_gaussian_noise_constant_sigma(rng):
    ramp = np.linspace(0.15, 0.85, 384)[None, :] * np.ones((256, 1))
    img = np.clip(ramp + 0.02 * rng.standard_normal(ramp.shape), 0, 1)
    est = estimate_nlf(img)
    assert est.channels == ("Y",)
    assert est.sigma.shape == (1, 256)
    v = est.valid[0]
    assert v[60:200].all()
    assert not v[:20].any()
    assert not v[-20:].any()
    np.testing.assert_allclose(est.sigma[0][v], 0.02, rtol=0.08)


def test_invalid_outside_samples_and_finite(rng):
    ramp = np.linspace(0.35, 0.6, 256)[None, :] * np.ones((192, 1))
    img = np.clip(ramp + 0.03 * rng.standard_normal(ramp.shape), 0, 1)
    est = estimate_nlf(img)
    assert not est.valid[0, :64].any()
    assert not est.valid[0, 192:].any()
    assert est.valid[0, 100:140].all()
    assert np.all(np.isfinite(est.sigma))
    assert np.all(est.sigma >= 0)


@pytest.mark.parametrize(
    ("dtype", "shape"),
    [(np.uint8, (96, 128, 3)), (np.uint16, (96, 128)), (np.float32, (96, 128, 1)),
     (np.float64, (96, 128, 3))],
)
def test_shapes_dtypes_unchanged_deterministic(dtype, shape):
    rng = np.random.default_rng(4)
    clean = smooth_scene(shape[0], shape[1], channels=shape[2] if len(shape) == 3 else 1)
    clean = clean.reshape(shape)
    img = np.clip(clean + 0.03 * rng.standard_normal(shape), 0, 1)
    if np.issubdtype(dtype, np.integer):
        img = np.round(img * np.iinfo(dtype).max).astype(dtype)
    else:
        img = img.astype(dtype)
    before = img.copy()
    a = estimate_nlf(img)
    b = estimate_nlf(img)
    np.testing.assert_array_equal(img, before)
    np.testing.assert_array_equal(a.sigma, b.sigma)
    C = 3 if len(shape) == 3 and shape[2] == 3 else 1
    assert a.sigma.shape == (C, 256)
    assert a.valid.shape == (C, 256)
    assert np.all(np.isfinite(a.sigma))
    assert np.all(a.sigma >= 0)
    assert abs(np.median(a.sigma[a.valid]) - 0.03) < 0.004


def test_identical_channels_estimated_once(rng):
    g = np.clip(smooth_scene(128, 160, 1)[..., 0] + 0.02 * rng.standard_normal((128, 160)), 0, 1)
    rgb = np.stack([g, g, g], axis=-1)
    est = estimate_nlf(rgb)
    assert est.params["identical_channels"]
    np.testing.assert_array_equal(est.sigma[0], est.sigma[1])
    np.testing.assert_array_equal(est.sigma[1], est.sigma[2])
    grey = estimate_nlf(g)
    np.testing.assert_allclose(est.sigma[0], grey.sigma[0])


def test_round_trip_leaves_the_fit_behind(camera_case):
    est = estimate_nlf(camera_case[0][:128, :128])
    assert est.fit is not None
    d = est.to_dict()
    assert "fit" not in d
    back = NLF.from_json(est.to_json())
    np.testing.assert_allclose(back.sigma, est.sigma)
    np.testing.assert_array_equal(back.valid, est.valid)
    assert back.params == est.params
    assert len(back.samples) == len(est.samples)
    assert back.fit is None
    # the options travel in params: a refit with them gives the same estimate
    opts = EstimateOptions.from_params(back.params)
    area = est.diagnostics["correlation_area"]  # "auto" resolves to the fit's similarity
    assert dataclasses.replace(opts, components=None).for_noise(area) == est.fit.options
    again = estimate_nlf(camera_case[0][:128, :128], options=opts)
    np.testing.assert_array_equal(again.sigma, est.sigma)


def test_rng_only_matters_for_large_images(rng):
    img = np.clip(smooth_scene(400, 600, 1)[..., 0] + 0.02 * rng.standard_normal((400, 600)), 0, 1)
    few = EstimateOptions(max_pixels=192 * 192 * 2)
    a = estimate_nlf(img, options=few, rng=1)
    b = estimate_nlf(img, options=few, rng=1)
    np.testing.assert_array_equal(a.sigma, b.sigma)
    whole = estimate_nlf(img, options=EstimateOptions(max_pixels=None))
    assert len(a.samples) < len(whole.samples)


def _two_level(rng):
    return np.where(rng.random((64, 64)) > 0.5, 0.8, 0.2)


@pytest.mark.parametrize(
    ("make", "kw", "match"),
    [
        (lambda r: np.full((64, 64), 0.4), {}, "constant"),
        (lambda r: r.random((16, 16)), {}, "too small"),
        (_two_level, {}, "distinct levels"),
        (lambda r: np.full((64, 64, 3), np.nan), {}, "NaN"),
        (lambda r: r.random((64, 64, 2)), {}, "shape"),
        (lambda r: r.random((64, 64)) * 2, {}, "expected \\[0, 1\\]"),
        (lambda r: r.random((40, 40)), {"block_sizes": (48,)}, "smaller than the smallest"),
    ],
)
def test_bad_input(rng, make, kw, match):
    with pytest.raises(InvalidInputError, match=match):
        estimate_nlf(make(rng), options=EstimateOptions(**kw))


@pytest.mark.parametrize(
    ("kw", "match"),
    [
        ({"envelope": "trimmed"}, "envelope must be one of 'mixture', 'min'; got 'trimmed'"),
        ({"likelihood": "x"}, "likelihood must be one of"),
        ({"extrapolation": "dictionary"}, "extrapolation must be one of 'local', 'prior'"),
        ({"rgb_similarity": (np.nan, 1.0)}, "rgb_similarity slope must be finite"),
        ({"rgb_similarity": (1.0, -1.0)}, "rgb_similarity curvature must be finite and >= 0"),
        ({"rgb_similarity": 3.0}, "rgb_similarity must be 'auto' or a pair"),
        ({"fine_scale_samples": "yes"}, "fine_scale_samples must be True or False"),
        ({"texture_test": -1.0}, "texture_test must be"),
        ({"components": 0}, "components must be None or an int >= 1"),
        ({"block_sizes": (18,)}, "multiple of 4"),
        ({"fit_order": 3}, "fit_order must be 1"),
        ({"max_pixels": 10}, "max_pixels must be None or an int >= 36864"),
        ({"examine_tol": 2.0}, "examine_tol must be None or in"),
    ],
)
def test_options_validated_once_with_a_clear_message(kw, match):
    with pytest.raises(InvalidInputError, match=match):
        EstimateOptions(**kw)


def test_every_envelope_option_has_its_method():
    from camnoise.single.envelope import ENVELOPE_METHODS
    from camnoise.single.options import ENVELOPES

    assert tuple(ENVELOPE_METHODS) == ENVELOPES
    assert len(dataclasses.fields(EstimateOptions)) <= 15  # 15th: noise_model (raw data)


def test_options_are_frozen_and_round_trip():
    o = EstimateOptions(block_sizes=[16, 24], texture_test=None, rgb_similarity=[1, 0])
    assert o.block_sizes == (16, 24)
    assert o.rgb_similarity == (1.0, 0.0)
    with pytest.raises(dataclasses.FrozenInstanceError):
        o.envelope = "min"  # type: ignore[misc]
    assert EstimateOptions.from_dict(o.to_dict()) == o
    with pytest.raises(InvalidInputError, match="unknown estimator options \\['s'\\]"):
        EstimateOptions.from_dict({"s": 0.1})


def test_frame_input_equals_its_array(tmp_path, camera_case):
    from PIL import Image

    path = tmp_path / "scene.png"
    Image.fromarray(camera_case[0][:160, :160]).save(path)
    frame = read_image(path)
    a = estimate_nlf(frame)
    b = estimate_nlf(frame.array)
    np.testing.assert_array_equal(a.sigma, b.sigma)
    np.testing.assert_array_equal(a.valid, b.valid)


def test_sixteen_bit_frame_is_normalized_by_its_bit_depth(tmp_path, camera_case):
    # a 16-bit PNG holding 12-bit data: the Frame scales by 4095, the dtype by 65535
    from PIL import Image

    grey = (camera_case[0][:160, :160, 1].astype(np.uint16) * 16).astype(np.uint16)
    path = tmp_path / "grey16.png"
    Image.fromarray(grey).save(path)
    frame = read_image(path, bit_depth=12)
    est = estimate_nlf(frame)
    ref = estimate_nlf(grey.astype(np.float64) / 4095.0)
    np.testing.assert_allclose(est.sigma, ref.sigma, rtol=1e-9, atol=1e-12)


def test_saturated_image_raises_estimation_error(rng):
    img = np.clip(0.97 + 0.05 * rng.standard_normal((96, 96)), 0, 1)  # nearly all clipped
    with pytest.raises(EstimationError, match="no usable noise samples") as info:
        estimate_nlf(img)
    assert isinstance(info.value.partial, NoiseSamples)


def test_noise_free_smooth_image_raises(rng):
    img = np.linspace(0.1, 0.9, 96)[:, None] + np.linspace(0, 0.05, 128)[None, :]
    # a noise-free plane: every affine fit is exact
    with pytest.raises(EstimationError, match="noise"):
        estimate_nlf(img)


def test_paper_likelihood_and_min_envelope_run(camera_case):
    img, truth = camera_case
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        est = estimate_nlf(img, options=EstimateOptions(envelope="min", likelihood="liu2006"))
    assert est.params["envelope"] == "min"
    assert est.params["likelihood"] == "liu2006"
    d = est.sigma - truth.sigma
    assert np.sqrt(np.mean(d**2)) < 0.02  # measured 0.0163 (0.0150 at s = 0.03)


def test_large_image_validated_whole_but_examined_on_tiles(rng):
    img = np.clip(smooth_scene(400, 600, 1)[..., 0] + 0.02 * rng.standard_normal((400, 600)), 0, 1)
    few = EstimateOptions(max_pixels=192 * 192 * 2)
    est = estimate_nlf(img.astype(np.float32), options=few, rng=3)
    assert est.samples.image_shape == (400, 600)
    assert abs(np.median(est.sigma[est.valid]) - 0.02) < 0.003
    bad = img.copy()
    bad[-1, -1] = np.nan  # outside every tile: still caught
    with pytest.raises(InvalidInputError, match="NaN"):
        estimate_nlf(bad, options=few)
    bad[-1, -1] = 1.5
    with pytest.raises(InvalidInputError, match="expected \\[0, 1\\]"):
        estimate_nlf(bad, options=few)
    with pytest.raises(InvalidInputError, match="shape"):
        estimate_nlf(np.zeros((400, 600, 2)), options=few)


def test_extrapolation_modes(camera_case):
    img, truth = camera_case
    crop = img[:, :160]  # covers part of the intensity range only
    a = estimate_nlf(crop, options=EstimateOptions(extrapolation="prior"))
    assert a.diagnostics["extrapolated_by"] == "prior"
    loc = estimate_nlf(crop)  # default "local": a MAP under the re-centred prior
    assert loc.diagnostics["extrapolated_by"] == "local"
    assert loc.params["prior_weight"] > 1
    assert len(loc.params["prior_shift"]) == loc.params["components"]
    np.testing.assert_array_equal(loc.valid, a.valid)
    err_loc = np.abs(loc.sigma - truth.sigma)[~loc.valid].max()
    err_loc_in = np.abs(loc.sigma - truth.sigma)[loc.valid].max()
    assert err_loc < 0.03
    assert err_loc <= np.abs(a.sigma - truth.sigma)[~a.valid].max() + 0.005
    assert err_loc_in <= np.abs(a.sigma - truth.sigma)[a.valid].max() + 0.005
    assert not a.valid.all()


# --------------------------------------------------------------------------- texture
def test_texture_test_option(camera_case):
    img, _ = camera_case
    tex = estimate_nlf(img, options=EstimateOptions(texture_test=3.0))
    assert tex.params["texture_test"] == 3.0
    assert tex.diagnostics["n_textured_dropped"] >= 0
    assert np.all(np.isfinite(tex.sigma))


def test_texture_test_drops_correlated_texture(rng):
    # Independent channel noise (σ = 0.02) on a ramp whose bottom half carries a
    # luminance texture shared by R, G, B: the cross-channel test flags the textured
    # blocks and keeps the plain ones.
    from camnoise._validate import check_image
    from camnoise.single.segment import extract
    from camnoise.single.texture import texture_keep

    H, W = 192, 256
    c = np.linspace(0.2, 0.8, W)[None, :] * np.ones((H, 1))
    tex = np.zeros((H, W))
    tex[H // 2 :] = 0.02 * rng.standard_normal((H - H // 2, W))
    clean = np.stack([c + tex] * 3, axis=-1)
    img = np.clip(clean + 0.02 * rng.standard_normal((H, W, 3)), 0, 1)
    blocks = extract(check_image(img), EstimateOptions(
        block_sizes=(16,), fine_scale_samples=False, texture_subtraction=None))
    samples, rho = blocks.samples, blocks.cross_channel
    assert rho.shape == samples.sigma.shape
    keep = texture_keep(samples, rho, 3.0, 1 / 32)
    textured = samples.sigma > 0.025  # σ̂ ≈ 0.028 in the textured half, 0.02 elsewhere
    assert textured.mean() > 0.3
    assert np.mean(keep[textured]) < 0.1
    assert np.mean(keep[~textured]) > 0.8
    # and the estimate with the test is at least as close to σ = 0.02
    plain = estimate_nlf(img)
    tested = estimate_nlf(img, options=EstimateOptions(texture_test=3.0))
    assert tested.diagnostics["n_textured_dropped"] > 0
    mid = plain.valid.all(axis=0) & (plain.intensity > 0.3) & (plain.intensity < 0.7)
    e_plain = np.median(np.abs(plain.sigma[:, mid] - 0.02))
    e_test = np.median(np.abs(tested.sigma[:, mid] - 0.02))
    assert e_test <= e_plain + 1e-4
    assert e_test < 0.002


# --------------------------------------------------------------------------- dark-end abscissa
def test_clean_abscissa_moves_dark_block_means_to_the_clean_intensity():
    """Near black a block's mean is lifted above the clean intensity (convex response
    toe, clipping at 0); the correction I - c τ τ' with the true curve undoes most of it."""
    from camnoise.model.crf import get_crf
    from camnoise.model.demosaic_truth import demosaic_moments
    from camnoise.model.simulate import simulate_noise, true_nlf
    from camnoise.single.extrapolate import ABSCISSA_MAX, to_clean_abscissa
    from camnoise.single.segment import extract

    truth = true_nlf(59, 0.10, 0.04)
    for level in (0.10, 0.15):
        img = np.full((192, 192, 3), level)
        noisy = simulate_noise(img, crf=59, sigma_s=0.10, sigma_c=0.04, quantize=8, rng=3)
        s = extract(noisy, EstimateOptions()).samples
        moved = to_clean_abscissa(s, truth.sigma)
        before = abs(np.median(s.intensity) - level)
        after = abs(np.median(moved.intensity) - level)
        # the lift the correction is for: the exact E f(X̄) - f(L) of the demosaiced camera
        mean = demosaic_moments(get_crf(59), 0.10, 0.04, intensity=[level])[0]
        lift = float(mean.mean()) - level
        assert lift > 0.008
        assert abs(before - lift) < 0.3 * lift, (level, before, lift)
        assert after < 0.3 * before, (level, before, after)
        np.testing.assert_array_equal(moved.sigma, s.sigma)
    bright = NoiseSamples(np.array([ABSCISSA_MAX + 0.1]), np.array([0.05]), np.array([256.0]),
                          np.array([0]), np.array([70.0]), channels=("R", "G", "B"))
    out = to_clean_abscissa(bright, truth.sigma)
    assert out.intensity[0] == bright.intensity[0]  # only the dark end is moved


def test_clean_abscissa_moves_bright_block_means_and_widens_their_dispersion():
    """Toward white the response compresses the noise: a block's mean sits below the
    clean intensity and its σ̂ scatter more; the falling curve moves the mean up by
    −c τ τ′ and divides k_eff by 1 + K τ′²."""
    from camnoise.model.simulate import simulate_noise, true_nlf
    from camnoise.single.extrapolate import SKEW_DISPERSION, to_clean_abscissa
    from camnoise.single.segment import extract

    truth = true_nlf(59, 0.16, 0.06)
    level = 0.82
    noisy = simulate_noise(np.full((192, 192, 3), level), crf=59, sigma_s=0.16, sigma_c=0.06,
                           quantize=8, rng=3)
    s = extract(noisy, EstimateOptions()).samples
    moved = to_clean_abscissa(s, truth.sigma)
    before = level - np.median(s.intensity)
    assert before > 0.01
    assert abs(level - np.median(moved.intensity)) < 0.5 * before
    slope = np.gradient(truth.sigma[1], truth.intensity)[round(level * 255)]
    g = s.channel == 1
    ratio = np.median(s.k_eff[g] / moved.k_eff[g])
    assert ratio == pytest.approx(1 + SKEW_DISPERSION * slope**2, rel=0.1)
    assert ratio > 1.3


def test_bright_end_of_a_compressive_response_is_not_read_low(monkeypatch):
    """Texture-free scene at high noise (crf 59, σs 0.16): without the shoulder's move and
    dispersion the band I 0.75–0.875 reads ≈ 0.90 of the truth, with them ≈ 0.93."""
    import camnoise.single.extrapolate as ce
    from camnoise.model.simulate import simulate_noise, true_nlf

    truth = np.sqrt(true_nlf(59, 0.16, 0.06).sigma ** 2 + 1 / (12 * 255**2))
    noisy = simulate_noise(smooth_scene(), crf=59, sigma_s=0.16, sigma_c=0.06, demosaic=True,
                           quantize=8, rng=11)
    img = np.round(noisy * 255).astype(np.uint8)
    band = (np.arange(256) >= 0.75 * 256) & (np.arange(256) < 0.875 * 256)

    def bright() -> float:
        return float(np.median(estimate_nlf(img).sigma[:, band] / truth[:, band]))

    on = bright()
    monkeypatch.setattr(ce, "SKEW_DISPERSION", 0.0)
    moved_only = bright()
    monkeypatch.setattr(ce, "BRIGHT_FROM", 2.0)
    off = bright()
    assert on > 0.925, on
    assert on > moved_only + 0.005 > off + 0.02, (on, moved_only, off)


def test_envelope_update_equals_full_recompute(camera_case):
    from camnoise.single.extrapolate import to_clean_abscissa

    img, truth = camera_case
    est = estimate_nlf(img)
    old = est.samples
    new = to_clean_abscissa(old, truth.sigma)
    assert np.count_nonzero(new.intensity != old.intensity) > 10
    o = EstimateOptions()
    env = lower_envelope(old, o)
    a = update_envelope(env, old, new, o)
    b = lower_envelope(new, o)
    for name in ("channel", "intensity", "sigma", "k", "bin", "n_samples"):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name), err_msg=name)


def test_dark_abscissa_correction_lifts_the_dark_valid_bins(camera_case, monkeypatch):
    """Texture-free scene through the Table-1 camera: uncorrected, the valid bins below
    I = 0.25 read 0.004 low (block means sit above the clean intensity there)."""
    import camnoise.single.extrapolate as ce

    img, truth = camera_case
    est = estimate_nlf(img)
    assert est.params["abscissa_shift"] == ce.ABSCISSA_SHIFT > 0
    monkeypatch.setattr(ce, "ABSCISSA_SHIFT", 0.0)
    off = estimate_nlf(img)
    assert off.params["abscissa_shift"] == 0.0
    dark = (truth.intensity < 0.25)[None, :]
    bias_on = (est.sigma - truth.sigma)[est.valid & dark].mean()
    bias_off = (off.sigma - truth.sigma)[off.valid & dark].mean()
    assert bias_off < -0.003
    assert bias_on > bias_off + 0.001, (bias_on, bias_off)
    rms_on = np.sqrt(np.mean((est.sigma - truth.sigma) ** 2))
    rms_off = np.sqrt(np.mean((off.sigma - truth.sigma) ** 2))
    assert rms_on <= rms_off + 1e-4


def test_check_choice_names_the_choices():
    from camnoise._validate import check_choice

    assert check_choice("envelope", "min", ("mixture", "min")) == "min"
    with pytest.raises(InvalidInputError, match="envelope must be one of 'mixture', 'min'; got"):
        check_choice("envelope", "max", ("mixture", "min"))
    with pytest.raises(InvalidInputError, match="got 1"):
        check_choice("envelope", 1, ("mixture", "min"))  # type: ignore[arg-type]


def test_white_noise_channels_keep_their_gains():
    # phones' channel gains differ (R/G ≈ 1.6): with white noise the channels are fitted
    # without the RGB similarity, which pulled R towards G (R/G read 1.46 with it)
    rng = np.random.default_rng(3)
    c = np.mgrid[0:256, 0:384][1] / 384.0
    base = 0.15 + 0.7 * c
    img = np.stack([base, np.clip(base * 0.9 + 0.05, 0, 1), base], -1)
    sig = np.array([0.032, 0.02, 0.03])
    noisy = np.clip(img + rng.standard_normal(img.shape) * sig, 0, 1)
    est = estimate_nlf(noisy)
    assert est.params["rgb_similarity_used"] == [0.0, 0.0]
    m = [float(np.median(est.sigma[k][est.valid[k]])) for k in range(3)]
    assert m[0] / m[1] == pytest.approx(1.6, rel=0.04)
    tied = estimate_nlf(noisy, options=EstimateOptions(rgb_similarity=RGB_SIMILARITY))
    mt = [float(np.median(tied.sigma[k][tied.valid[k]])) for k in range(3)]
    assert mt[0] / mt[1] < 0.95 * 1.6


def test_white_noise_on_no_supported_bin_is_measured_again_on_small_blocks(shared_data,
                                                                          monkeypatch):
    # a phone pair (white noise after a third party's resize to 256x256) whose default
    # blocks support no bin: measured again on 8-16 px blocks instead of the prior's curve
    d = shared_data / "real_pairs" / "sidd_small_resized"
    name = "0195_009_IP_01600_04000_5500_L.png"
    noisy, mean = (read_image(d / k / name).array for k in ("noisy", "gt"))
    k = np.minimum((mean * 32).astype(int), 31)
    truth, count = np.full((3, 32), np.nan), np.zeros((3, 32))
    for c in range(3):
        for b in range(32):
            r = (noisy - mean)[..., c][k[..., c] == b]
            if r.size >= 300:
                truth[c, b], count[c, b] = r.std(), r.size

    def error(nlf: NLF) -> float:
        est = nlf.sigma.reshape(3, 32, -1).mean(axis=2)
        ok = count > 0
        return float(np.average(np.abs(est[ok] - truth[ok]) / truth[ok], weights=count[ok]))

    est = estimate_nlf(noisy, rng=0)
    assert est.params["block_sizes_used"] == [8, 12, 16]
    assert est.params["block_sizes"] == [16, 24, 32]  # the options given
    assert error(est) < 0.08  # measured 0.04
    monkeypatch.setattr(EstimateOptions, "for_support", lambda self, *a: self)
    first = estimate_nlf(noisy, rng=0)
    assert first.valid.any(axis=1).sum() <= 1  # at most one channel measured a bin
    assert error(first) > 0.15  # the prior's curve: 0.21
    monkeypatch.undo()
    # correlated (demosaiced) noise, measured bins, shared texture and block sizes the
    # caller chose keep the given options
    o = EstimateOptions()
    none, some = np.zeros((3, 256), bool), np.ones((3, 256), bool)
    assert o.for_support([1.0, 1.2, 1.1], none, 0.1).block_sizes == (8, 12, 16)
    assert o.for_support([1.0, 1.2, 1.1], none, 0.1).rgb_similarity == "auto"
    assert o.for_support([12.0, 7.0, 12.0], none, 0.1) is o
    assert o.for_support([1.0, 1.2, 1.1], some, 0.1) is o
    assert o.for_support([1.0, 1.2, 1.1], none, 0.9) is o
    given = EstimateOptions(block_sizes=(16, 24, 32, 48))
    assert given.for_support([1.0, 1.2, 1.1], none, 0.1) is given
    tied = EstimateOptions(rgb_similarity=(0.0, 0.0))
    assert tied.for_support([1.0, 1.2, 1.1], none, 0.1) is tied
