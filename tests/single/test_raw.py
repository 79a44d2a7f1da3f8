"""Single raw photo → σ²(x) = a·x + b (+ (p·x)²) per colour, against known synthetic noise."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from lab.rawscenes import make_raw

import camnoise
from camnoise.errors import EstimationError, InvalidInputError
from camnoise.io import Frame
from camnoise.single.options import EstimateOptions
from camnoise.single.raw import _clip_factor, combine_fits

RAW = EstimateOptions(noise_model="poisson-gaussian")


def scene(rows: int = 384, cols: int = 576, top: float = 1.0) -> np.ndarray:
    """A smooth linear scene (M, N, 3): a log ramp across, a gentle tilt down, colours apart."""
    ramp = np.exp(np.linspace(np.log(1e-3), np.log(top), cols))[None, :]
    tilt = np.linspace(0.9, 1.0, rows)[:, None]
    return np.stack([ramp * tilt * f for f in (0.6, 1.0, 0.8)], axis=-1)


def colours(nlf):
    return nlf.params["raw"]["colours"]


@pytest.mark.parametrize(("sqrt_a", "sqrt_b", "bits"), [(0.0026, 0.0003, 14), (0.02, 0.0012, 12),
                                                        (0.005, 0.00008, 14)])
def test_recovers_a_and_b_of_a_known_camera(sqrt_a, sqrt_b, bits):
    r = make_raw(scene(), sqrt_a=sqrt_a, sqrt_b=sqrt_b, bits=bits, exposure=0.8, rng=3)
    nlf = camnoise.estimate_nlf(r.frame)  # a CFA Frame goes the Poisson–Gaussian way itself
    assert nlf.method == "poisson-gaussian"
    assert nlf.channels == ("R", "G1", "G2", "B")
    assert nlf.sigma.shape == (4, 256)
    fs = 2**bits - 1 - {12: 256, 14: 1024}[bits]
    for v in colours(nlf).values():
        assert v["a"] == pytest.approx(r.a, rel=0.05)
        # b within 15 %, or 0.3 DN in σ at black
        dn = abs(np.sqrt(max(v["b"], 0)) - np.sqrt(r.b)) * fs
        assert abs(v["b"] / r.b - 1) < 0.15 or dn < 0.3
        assert v["a_interval"][0] < v["a"] < v["a_interval"][1]
    # the curve is σ of the model on the grid, G1 and G2 one colour
    g = nlf.intensity[128]
    v = colours(nlf)["G"]
    assert nlf.sigma[1, 128] == pytest.approx(np.sqrt(v["a"] * g + v["b"] + (v["p"] * g) ** 2))
    np.testing.assert_array_equal(nlf.sigma[1], nlf.sigma[2])


def test_deterministic_and_input_unchanged():
    r = make_raw(scene(), sqrt_a=0.01, sqrt_b=0.0003, bits=12, rng=1)
    before = r.frame.data.copy()
    a = camnoise.estimate_nlf(r.frame, rng=5)
    b = camnoise.estimate_nlf(r.frame, rng=5)
    np.testing.assert_array_equal(a.sigma, b.sigma)
    np.testing.assert_array_equal(r.frame.data, before)
    assert a.params["raw"] == b.params["raw"]


def test_clipped_highlights_do_not_bias_a():
    # 30 % of the scene above white: blocks next to the clip are truncated normals
    r = make_raw(scene(), sqrt_a=0.02, sqrt_b=0.0003, bits=14, exposure=1.6,
                 exposure_percentile=80, rng=2)
    assert np.mean(r.frame.data == 2**14 - 1) > 0.1
    nlf = camnoise.estimate_nlf(r.frame)
    for v in colours(nlf).values():
        assert v["a"] == pytest.approx(r.a, rel=0.05)
        assert v["range"][1] > 0.6  # the fit reaches up towards the clip


def test_clip_factor_is_the_truncated_normal_sigma(rng):
    z = rng.standard_normal(400_000)
    for x, lo, hi in ((0.9, -np.inf, 1.0), (0.05, 0.0, np.inf), (0.5, 0.45, 0.52)):
        s = 0.05
        v = x + s * z
        kept = v[(v > lo) & (v < hi)]
        assert _clip_factor(np.array([x]), np.array([s]), lo, hi)[0] == pytest.approx(
            kept.std() / s, rel=0.01)


def test_black_level_set_too_low_gives_negative_b():
    r = make_raw(scene(), sqrt_a=0.01, sqrt_b=0.0003, bits=14, rng=4)
    f, d = r.frame, 30.0  # declared black 30 DN low: x reads high, b = b_true - a d (scaled)
    fs_t, fs_d = 2**14 - 1 - 1024.0, 2**14 - 1 - 1024.0 + d
    nlf = camnoise.estimate_nlf(Frame(f.data, f.offset - d, 1 / fs_d, f.meta))
    b_decl = r.b * (fs_t / fs_d) ** 2 - d * r.a * fs_t / fs_d**2
    assert b_decl < 0
    for v in colours(nlf).values():
        assert v["a"] == pytest.approx(r.a * fs_t / fs_d, rel=0.05)
        assert v["b"] == pytest.approx(b_decl, rel=0.2)


def test_masked_pixels_give_b_where_the_scene_has_no_dark_part():
    bright = scene(cols=384) * 0.5 + 0.3  # nothing below 30 % of full scale
    r = make_raw(bright, sqrt_a=0.01, sqrt_b=0.0012, bits=14, exposure=0.8, rng=6)
    fs = 2**14 - 1 - 1024
    without = camnoise.estimate_nlf(r.frame)
    n = 20000
    meta = {**r.frame.meta, "masked": {"n": [n] * 4, "mean": [1024.0] * 4,
                                       "var": [r.b * fs**2] * 4}}
    masked = camnoise.estimate_nlf(Frame(r.frame.data, r.frame.offset, r.frame.scale, meta))
    for c in "RGB":
        w0, w1 = (np.diff(colours(e)[c]["b_interval"])[0] for e in (without, masked))
        assert w1 < 0.5 * w0
        assert colours(masked)[c]["b"] == pytest.approx(r.b, rel=0.15)
        assert colours(masked)[c]["range"][0] == pytest.approx(0.0, abs=1e-9)


def test_fixed_pattern_is_modelled_not_taken_as_gain():
    # 1 % pixel-to-pixel sensitivity at low noise: (p x)^2 bends σ² up
    r = make_raw(scene(), sqrt_a=0.0026, sqrt_b=0.0003, bits=14, prnu=0.01, rng=7)
    nlf = camnoise.estimate_nlf(r.frame)
    for v in colours(nlf).values():
        assert v["a"] == pytest.approx(r.a, rel=0.10)
        assert v["p"] == pytest.approx(0.01, rel=0.2)


def test_linear_sensor_array_and_mono_planes():
    r = make_raw(scene(), sqrt_a=0.01, sqrt_b=0.0003, bits=14, rng=8)
    mono = ((r.frame.data[..., 1].astype(float) - 1024) / (2**14 - 1 - 1024)).clip(0, 1)
    nlf = camnoise.estimate_nlf(mono, options=RAW)
    assert nlf.channels == ("Y",)
    assert colours(nlf)["Y"]["a"] == pytest.approx(r.a, rel=0.05)


def test_posterior_bands_and_intervals():
    r = make_raw(scene(), sqrt_a=0.01, sqrt_b=0.0003, bits=12, rng=9)
    post = camnoise.sample_posterior(r.frame, rng=1)
    raw = post.diagnostics["raw"]
    assert raw["interval_method"] == "laplace"
    for v in raw["colours"].values():
        assert v["a_interval"][0] < r.a < v["a_interval"][1]
    assert np.all(post.lower <= post.median)
    assert np.all(post.median <= post.upper)
    again = camnoise.sample_posterior(camnoise.estimate_nlf(r.frame, rng=1), rng=1)
    np.testing.assert_array_equal(again.upper, camnoise.sample_posterior(
        camnoise.estimate_nlf(r.frame, rng=1), rng=1).upper)


def test_combined_shots_tighten_the_interval():
    fits = [camnoise.estimate_nlf(make_raw(scene(), sqrt_a=0.01, sqrt_b=0.0003, bits=12,
                                           rng=20 + k).frame).fit for k in range(3)]
    one = camnoise.estimate_nlf(make_raw(scene(), sqrt_a=0.01, sqrt_b=0.0003, bits=12,
                                         rng=20).frame)
    fit, summ = combine_fits(fits)
    assert fit.shots == 3
    assert summ["shots"] == 3
    for c, v in summ["colours"].items():
        assert v["a"] == pytest.approx(1e-4, rel=0.03)
        assert np.diff(v["a_interval"]) < np.diff(colours(one)[c]["a_interval"])
    mono = dataclasses.replace(fits[0], colours=("Y",))
    with pytest.raises(InvalidInputError, match="different colour planes"):
        combine_fits([fits[0], mono])


def test_bad_input():
    with pytest.raises(InvalidInputError, match="finite planes"):
        camnoise.estimate_nlf(np.full((64, 64), np.nan), options=RAW)
    with pytest.raises(InvalidInputError, match="at least 32x32"):
        camnoise.estimate_nlf(np.zeros((16, 64)), options=RAW)
    with pytest.raises(EstimationError, match="intensity level"):
        camnoise.estimate_nlf(np.full((64, 64), 0.5), options=RAW)
    with pytest.raises(InvalidInputError, match="noise_model"):
        EstimateOptions(noise_model="raw")
