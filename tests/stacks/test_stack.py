"""Tests of camnoise.stacks.stack.measure_stack_nlf against stacks of known NLF."""

from __future__ import annotations

import numpy as np
import pytest

from camnoise.errors import CamnoiseWarning, InvalidInputError, StackMismatchError
from camnoise.io.readers import Frame
from camnoise.nlf import StackNLF
from camnoise.stacks.stack import StackInterrupted, StackOptions, measure_stack_nlf

A, B = 0.002, 1e-5  # σ² = A I + B


def truth(intensity):
    return np.sqrt(A * intensity + B)


def ramp(rows=64, cols=1024, lo=0.1, hi=0.9):
    return np.tile(np.linspace(lo, hi, cols), (rows, 1))


def frames_of(scene, n, rng, sigma=None):
    s = truth(scene) if sigma is None else sigma
    return [scene + rng.standard_normal(scene.shape) * s for _ in range(n)]


def coverage(res, tr, c=0):
    v = res.valid[c]
    return float(np.mean((res.lower[c][v] <= tr[v]) & (tr[v] <= res.upper[c][v])))


def rel_rms(res, tr, c=0):
    v = res.valid[c]
    return float(np.sqrt(np.mean(((res.sigma[c][v] - tr[v]) / tr[v]) ** 2)))


# --------------------------------------------------------------------------- the bars
@pytest.mark.parametrize("n", [2, 8, 29, 100])
def test_known_nlf_within_interval_in_95_percent_of_bins(n):
    scene = ramp()
    covs, errs = [], []
    for seed in (11, 12, 13):
        rng = np.random.default_rng(seed)
        res = measure_stack_nlf(frames_of(scene, n, rng), StackOptions(drift="none"))
        tr = truth(res.intensity)
        assert res.valid[0].sum() > 180
        covs.append(coverage(res, tr))
        errs.append(rel_rms(res, tr))
    cov = float(np.mean(covs))
    assert 0.91 <= cov <= 0.99, cov
    # relative error of σ from n pixels: 1 / sqrt(2 n (N - 1)); here n = 64 * 4 per bin
    predicted = 1.0 / np.sqrt(2 * 256 * (n - 1))
    assert np.mean(errs) == pytest.approx(predicted, rel=0.2)


def test_error_shrinks_like_inverse_sqrt_n():
    scene = ramp()
    err = {}
    for n in (2, 8, 29, 100):
        rng = np.random.default_rng(100 + n)
        res = measure_stack_nlf(frames_of(scene, n, rng), StackOptions(drift="none"))
        err[n] = rel_rms(res, truth(res.intensity))
    for n in (8, 29, 100):
        assert err[2] / err[n] == pytest.approx(np.sqrt((n - 1) / 1), rel=0.2)


def test_correlated_demosaiced_noise_intervals_stay_honest():
    from camnoise.model.simulate import DEMOSAIC_FACTORS, bayer_mosaic, demosaic_bilinear

    rng = np.random.default_rng(7)
    scene = np.dstack([ramp(128, 512, 0.15, 0.85)] * 3)
    clean = demosaic_bilinear(bayer_mosaic(scene))
    sig = truth(scene)
    frames = [
        scene
        + demosaic_bilinear(bayer_mosaic(scene + rng.standard_normal(scene.shape) * sig))
        - clean
        for _ in range(8)
    ]
    res = measure_stack_nlf(frames, StackOptions(drift="none"))
    F = res.corrections["correlation_factor"]
    assert F[1] == pytest.approx(2.1, rel=0.1)  # bilinear G: analytic 2.1
    assert F[0] > 3.0
    assert F[2] > 3.0
    covs = [coverage(res, DEMOSAIC_FACTORS[c] * truth(res.intensity), c) for c in range(3)]
    assert np.mean(covs) >= 0.9, covs


def test_pair_is_emva_pair_estimate():
    rng = np.random.default_rng(3)
    a = np.full((200, 300), 0.5) + rng.normal(0, 0.01, (200, 300))
    b = np.full((200, 300), 0.5) + rng.normal(0, 0.01, (200, 300))
    res = measure_stack_nlf([a, b], StackOptions(drift="none"))
    k = int(np.argmax(res.count[0]))
    m = 0.5 * (a + b)
    inbin = np.floor(m * 256).astype(int) == k
    expect = np.sqrt(np.mean(((a - b)[inbin]) ** 2 / 2))
    assert res.sigma[0, k] == pytest.approx(expect, rel=1e-9)
    assert res.n_frames == 2


# --------------------------------------------------------------------------- inputs
@pytest.mark.parametrize("dtype", [np.uint8, np.uint16, np.float32, np.float64])
def test_dtypes_and_inputs_unchanged(dtype):
    rng = np.random.default_rng(9)
    scene = ramp(32, 512)
    fl = frames_of(scene, 6, rng, sigma=0.01)
    if np.issubdtype(dtype, np.integer):
        full = np.iinfo(dtype).max
        fl = [np.clip(np.rint(f * full), 0, full).astype(dtype) for f in fl]
    else:
        fl = [f.astype(dtype) for f in fl]
    copies = [f.copy() for f in fl]
    res = measure_stack_nlf(fl, StackOptions(drift="none", min_pixels_per_bin=20))
    for f, c in zip(fl, copies, strict=True):
        np.testing.assert_array_equal(f, c)
    q = 1 / 12 / 255**2 if dtype == np.uint8 else 0.0  # 8-bit quantization adds 1/12 LSB²
    med = float(np.nanmedian(np.where(res.valid[0], res.sigma[0], np.nan)))
    assert med == pytest.approx(np.sqrt(0.01**2 + q), rel=0.05)
    assert isinstance(res, StackNLF)
    assert not np.isnan(res.sigma[res.valid]).any()


@pytest.mark.parametrize("shape", [(40, 60), (40, 60, 3), (20, 30, 4)])
def test_shapes_give_one_row_per_channel(shape):
    rng = np.random.default_rng(1)
    base = np.broadcast_to(
        np.linspace(0.2, 0.8, shape[1])[None, :, None]
        if len(shape) == 3
        else np.linspace(0.2, 0.8, shape[1])[None, :],
        shape,
    )
    frames = [base + rng.normal(0, 0.01, shape) for _ in range(4)]
    res = measure_stack_nlf(frames, StackOptions(min_pixels_per_bin=5, drift="none"))
    c = 1 if len(shape) == 2 else shape[2]
    assert res.sigma.shape == (c, 256)
    assert len(res.channels) == c
    if c == 4:
        assert res.channels == ("R", "G1", "G2", "B")


def test_frames_with_metadata_and_mismatch_errors():
    rng = np.random.default_rng(2)
    a = (rng.random((20, 30)) * 4000).astype(np.uint16)
    fa = Frame(a, 0.0, 1 / 4095, {"exposure": 0.01, "clip_low": 0, "clip_high": 4095})
    fb = Frame(a, 0.0, 1 / 4095, {"exposure": 0.02, "clip_low": 0, "clip_high": 4095})
    with pytest.raises(StackMismatchError, match="exposure"):
        measure_stack_nlf([fa, fb])
    with pytest.raises(StackMismatchError, match="shape"):
        measure_stack_nlf([np.zeros((20, 30)) + 0.5, np.zeros((20, 31)) + 0.5])
    with pytest.raises(StackMismatchError, match="dtype"):
        measure_stack_nlf([a, a.astype(np.float64) / 65535])
    fc = Frame(a, 0.0, 1 / 65535, {})
    with pytest.raises(StackMismatchError, match="bit depth"):
        measure_stack_nlf([Frame(a, 0.0, 1 / 4095, {}), fc])


def test_bad_arguments():
    f = [np.full((10, 10), 0.5)] * 3
    with pytest.raises(InvalidInputError, match="at least 2 frames"):
        measure_stack_nlf(f[:1])
    with pytest.raises(InvalidInputError, match="empty"):
        measure_stack_nlf([])
    with pytest.raises(InvalidInputError, match="registration"):
        measure_stack_nlf(f, StackOptions(registration="magic"))
    with pytest.raises(InvalidInputError, match="confidence"):
        measure_stack_nlf(f, StackOptions(confidence=1.5))
    with pytest.raises(InvalidInputError, match="sequence"):
        measure_stack_nlf(iter(f), StackOptions(outlier_sigma=5.0))
    with pytest.raises(InvalidInputError, match="shape"):
        measure_stack_nlf([np.zeros(5), np.zeros(5)])


# --------------------------------------------------------------------------- real-stack problems
def test_clipped_pixels_are_excluded():
    rng = np.random.default_rng(4)
    scene = ramp(64, 512, 0.1, 0.9)
    scene[:, :100] = 1.0  # saturated region
    frames = [np.clip(scene + rng.normal(0, 0.01, scene.shape), 0, 1) for _ in range(5)]
    frames = [np.where(scene >= 1.0, 1.0, f) for f in frames]
    res = measure_stack_nlf(frames, StackOptions(drift="none", min_pixels_per_bin=20))
    assert res.corrections["clipped_or_nonfinite_pixels"] >= 64 * 100
    assert not res.valid[0, -1]
    med = float(np.nanmedian(res.sigma[0][res.valid[0]]))
    assert med == pytest.approx(0.01, rel=0.05)


def test_drift_is_measured_and_corrected():
    rng = np.random.default_rng(6)
    scene = ramp(64, 512)
    gains = [1.0, 1.03, 0.97, 1.05, 0.99, 1.02]
    frames = [g * (scene + rng.normal(0, 0.005, scene.shape)) for g in gains]
    fixed = measure_stack_nlf(frames, StackOptions(drift="correct", min_pixels_per_bin=20))
    raw = measure_stack_nlf(frames, StackOptions(drift="none", min_pixels_per_bin=20))
    np.testing.assert_allclose(fixed.corrections["drift_ratios"], gains, rtol=2e-3)
    assert fixed.corrections["drift_max_abs"] == pytest.approx(0.05, abs=2e-3)
    v = fixed.valid[0] & raw.valid[0]
    hi = v & (fixed.intensity > 0.6)
    assert np.median(fixed.sigma[0][hi]) == pytest.approx(0.005, rel=0.1)
    assert np.median(raw.sigma[0][hi]) > 0.015


def test_small_shifts_are_registered():
    cv2 = pytest.importorskip("cv2")
    rng = np.random.default_rng(8)
    big = cv2.GaussianBlur(rng.random((140, 180)), (0, 0), 3)
    big = 0.1 + 0.8 * (big - big.min()) / (big.max() - big.min())
    shifts = [(0, 0), (2, -1), (-3, 2), (1, 3)]
    frames = [
        big[10 + dy : 130 + dy, 10 + dx : 170 + dx] + rng.normal(0, 0.005, (120, 160))
        for dy, dx in shifts
    ]
    reg = measure_stack_nlf(
        frames,
        StackOptions(registration="phase", max_shift=5, drift="none", min_pixels_per_bin=10),
    )
    got = np.array(reg.corrections["shifts"])  # content motion: minus the crop offsets
    np.testing.assert_array_equal(np.rint(got), -np.array(shifts))
    np.testing.assert_allclose(got, -np.array(shifts), atol=0.5)
    assert np.nanmedian(reg.sigma[0][reg.valid[0]]) == pytest.approx(0.005, rel=0.15)
    plain = measure_stack_nlf(frames, StackOptions(drift="none", min_pixels_per_bin=10))
    assert np.nanmedian(plain.sigma[0][plain.valid[0]]) > 0.02
    with pytest.raises(StackMismatchError, match="max_shift"):
        measure_stack_nlf(frames, StackOptions(registration="phase", max_shift=1))


def test_moving_object_is_rejected():
    rng = np.random.default_rng(10)
    scene = ramp(64, 512)
    frames = frames_of(scene, 16, rng, sigma=0.01)
    frames[3] = frames[3].copy()
    frames[3][10:30, 100:200] = 0.95  # an object passes
    frames[9] = frames[9].copy()
    frames[9][30:50, 300:420] = 0.05
    clean = measure_stack_nlf(
        frames, StackOptions(outlier_sigma=5.0, drift="none", min_pixels_per_bin=20)
    )
    dirty = measure_stack_nlf(frames, StackOptions(drift="none", min_pixels_per_bin=20))
    frac = clean.corrections["outlier_fraction"]
    assert 20 * 100 + 20 * 120 <= clean.corrections["outliers_rejected"] <= 1.5 * (4400)
    assert frac < 0.01
    v = clean.valid[0]
    assert np.max(np.abs(clean.sigma[0][v] / 0.01 - 1)) < 0.1
    assert np.max(dirty.sigma[0][dirty.valid[0]]) > 0.03


def test_fixed_pattern_noise_is_separated_on_a_flat_field():
    rng = np.random.default_rng(12)
    gain = 1 + rng.normal(0, 0.02, (128, 128))  # PRNU 2 %
    flat = 0.5 * gain
    frames = [flat + rng.normal(0, 0.004, flat.shape) for _ in range(20)]
    res = measure_stack_nlf(frames, StackOptions(drift="none", min_pixels_per_bin=50))
    spatial = res.meta["spatial"]["Y"]
    assert spatial["prnu_percent"] == pytest.approx(2.0, rel=0.05)
    v = res.valid[0]
    assert np.nanmedian(res.sigma[0][v]) == pytest.approx(0.004, rel=0.05)
    # per-bin FPN (binned by the neighbours' mean): 2 % of 0.5
    fpn = res.fpn_sigma[0][np.isfinite(res.fpn_sigma[0])]
    assert fpn.size >= 3
    assert np.median(fpn) == pytest.approx(0.01, rel=0.1)


def test_early_stop_on_interval_width():
    rng = np.random.default_rng(13)
    scene = ramp(64, 512)
    frames = (scene + rng.normal(0, 0.01, scene.shape) for _ in range(200))
    res = measure_stack_nlf(
        frames, StackOptions(stop_relative_width=0.2, stop_check_every=2, drift="none")
    )
    assert res.n_frames < 200
    assert "stopped_early" in res.corrections
    w = (res.upper - res.lower)[res.valid] / res.sigma[res.valid]
    assert w.max() <= 0.2


def test_checkpoint_resume_is_identical(tmp_path):
    rng = np.random.default_rng(14)
    scene = np.dstack([ramp(48, 256)] * 3)
    frames = frames_of(scene, 11, rng, sigma=0.01)
    full = measure_stack_nlf(frames, StackOptions(min_pixels_per_bin=10))
    ck = tmp_path / "ck.npz"
    with pytest.raises(StackInterrupted):
        measure_stack_nlf(
            frames,
            StackOptions(min_pixels_per_bin=10, checkpoint_every=2),
            checkpoint=ck,
            stop_after=5,
        )
    assert ck.exists()
    resumed = measure_stack_nlf(
        frames, StackOptions(min_pixels_per_bin=10, checkpoint_every=2), checkpoint=ck
    )
    assert not ck.exists()
    for name in ("sigma", "lower", "upper", "count", "valid", "fpn_sigma"):
        np.testing.assert_array_equal(getattr(resumed, name), getattr(full, name))
    assert resumed.corrections == full.corrections
    # a checkpoint of other frames is refused
    with pytest.raises(StackInterrupted):
        measure_stack_nlf(frames, StackOptions(min_pixels_per_bin=10), checkpoint=ck, stop_after=3)
    with pytest.raises(InvalidInputError, match="different settings"):
        measure_stack_nlf(frames, StackOptions(min_pixels_per_bin=11), checkpoint=ck)


def test_checkpoint_resume_with_outlier_rejection(tmp_path):
    rng = np.random.default_rng(15)
    scene = ramp(32, 256)
    frames = frames_of(scene, 9, rng, sigma=0.01)
    full = measure_stack_nlf(frames, StackOptions(min_pixels_per_bin=10, outlier_sigma=5.0))
    ck = tmp_path / "ck.npz"
    for stop in (4, 12):  # once in pass 1, once in pass 2
        with pytest.raises(StackInterrupted):
            measure_stack_nlf(
                frames,
                StackOptions(min_pixels_per_bin=10, outlier_sigma=5.0, checkpoint_every=1),
                checkpoint=ck,
                stop_after=stop,
            )
    resumed = measure_stack_nlf(
        frames, StackOptions(min_pixels_per_bin=10, outlier_sigma=5.0), checkpoint=ck
    )
    np.testing.assert_array_equal(resumed.sigma, full.sigma)


def test_reads_paths_and_is_deterministic(tmp_path):
    cv2 = pytest.importorskip("cv2")
    rng = np.random.default_rng(16)
    scene = ramp(40, 300)
    paths = []
    for k, f in enumerate(frames_of(scene, 4, rng, sigma=0.01)):
        p = tmp_path / f"f{k}.png"
        cv2.imwrite(str(p), np.clip(np.rint(f * 65535), 0, 65535).astype(np.uint16))
        paths.append(p)
    a = measure_stack_nlf(paths, StackOptions(min_pixels_per_bin=10))
    b = measure_stack_nlf(
        [str(p) for p in paths], StackOptions(min_pixels_per_bin=10), prefetch=False
    )
    np.testing.assert_array_equal(a.sigma, b.sigma)
    assert a.meta["frames"] == [str(p) for p in paths]
    rt = StackNLF.from_json(a.to_json())
    np.testing.assert_array_equal(rt.count, a.count)


def test_memory_does_not_grow_with_n():
    import tracemalloc

    scene = ramp(64, 512)
    peaks = {}
    for n in (4, 24):
        rng = np.random.default_rng(n)
        frames = (scene + rng.normal(0, 0.01, scene.shape) for _ in range(n))
        tracemalloc.start()
        measure_stack_nlf(frames, StackOptions(drift="none"), prefetch=False)
        peaks[n] = tracemalloc.get_traced_memory()[1]
        tracemalloc.stop()
    assert peaks[24] < 1.2 * peaks[4]


def _u16(frames):
    return [np.clip(np.rint(f * 65535), 0, 65535).astype(np.uint16) for f in frames]


def test_integer_sums_match_float_welford():
    rng = np.random.default_rng(17)
    scene = np.dstack([ramp(32, 256)] * 3)
    ints = _u16(frames_of(scene, 9, rng, sigma=0.01))
    floats = [f / 65535.0 for f in ints]
    a = measure_stack_nlf(ints, StackOptions(min_pixels_per_bin=10, drift="none"))
    b = measure_stack_nlf(floats, StackOptions(min_pixels_per_bin=10, drift="none"))
    np.testing.assert_array_equal(a.count, b.count)
    np.testing.assert_allclose(a.sigma, b.sigma, rtol=1e-6)
    np.testing.assert_allclose(a.fpn_sigma, b.fpn_sigma, rtol=1e-5, atol=1e-8)
    assert "accumulator_float_from_frame" not in a.corrections


def test_integer_path_switches_to_float_on_drift(tmp_path):
    rng = np.random.default_rng(18)
    scene = ramp(32, 256)
    fl = frames_of(scene, 8, rng, sigma=0.005)
    fl[5] = fl[5] * 1.04
    ints = _u16(fl)
    a = measure_stack_nlf(ints, StackOptions(min_pixels_per_bin=10))
    b = measure_stack_nlf([f / 65535.0 for f in ints], StackOptions(min_pixels_per_bin=10))
    assert a.corrections["accumulator_float_from_frame"] == 5
    np.testing.assert_allclose(a.sigma, b.sigma, rtol=1e-5)
    assert np.nanmedian(a.sigma[0][a.valid[0]]) == pytest.approx(0.005, rel=0.1)
    # checkpoint on both sides of the switch, resumed identically
    ck = tmp_path / "ck.npz"
    for stop in (3, 6):
        with pytest.raises(StackInterrupted):
            measure_stack_nlf(
                ints,
                StackOptions(min_pixels_per_bin=10, checkpoint_every=1),
                checkpoint=ck,
                stop_after=stop,
            )
        resumed = measure_stack_nlf(ints, StackOptions(min_pixels_per_bin=10), checkpoint=ck)
        np.testing.assert_array_equal(resumed.sigma, a.sigma)


def test_read_error_in_prefetch_thread_reaches_the_caller(tmp_path):
    cv2 = pytest.importorskip("cv2")
    from camnoise.errors import ReadError

    p = tmp_path / "a.png"
    cv2.imwrite(str(p), np.full((20, 20), 30000, np.uint16))
    with pytest.raises(ReadError, match=r"missing\.png"):
        measure_stack_nlf([p, p, tmp_path / "missing.png"])


# --------------------------------------------------------------------------- options
def test_the_same_frame_twice_is_an_error_naming_both(tmp_path):
    # Identical pixels twice (a file given twice, or its copy) would read σ low or zero.
    from camnoise.outputs import report

    rng = np.random.default_rng(17)
    a = ramp(32, 256) + rng.normal(0, 0.01, (32, 256))
    b = ramp(32, 256) + rng.normal(0, 0.01, (32, 256))
    with pytest.raises(StackMismatchError, match=r"frame 2 \(#2\) has the pixels of frame 0"):
        measure_stack_nlf([a, b, a.copy()], StackOptions(drift="none", min_pixels_per_bin=10))
    p, q = tmp_path / "a.png", tmp_path / "b.png"
    p.write_bytes(report.encode_png(np.clip(a, 0, 1), bits=16))
    q.write_bytes(report.encode_png(np.clip(b, 0, 1), bits=16))
    with pytest.raises(StackMismatchError, match=r"a\.png\) is the same file as frame 0"):
        measure_stack_nlf([p, q, p])
    # constant (e.g. saturated) frames repeat without being duplicates
    flat = np.full((32, 32), 0.5)
    with pytest.warns(CamnoiseWarning, match="identical"):
        res = measure_stack_nlf([flat, flat.copy()], StackOptions(drift="none"))
    assert res.n_frames == 2


def test_options_are_validated_once_with_clear_errors():
    with pytest.raises(InvalidInputError, match="drift must be one of 'none', 'measure'"):
        StackOptions(drift="fix")
    with pytest.raises(InvalidInputError, match="min_frames must be an integer >= 2"):
        StackOptions(min_frames=1)
    with pytest.raises(InvalidInputError, match="max_clipped_fraction"):
        StackOptions(max_clipped_fraction=1.5)
    with pytest.raises(InvalidInputError, match="unknown stack option 'min_count'"):
        StackOptions.from_dict({"min_count": 3})
    with pytest.raises(InvalidInputError, match="unknown stack option 'speed'"):
        measure_stack_nlf([np.zeros((4, 4))] * 2, {"speed": 3})
    o = StackOptions.from_dict({"drift": "none", "confidence": 0.9})
    assert o == StackOptions(drift="none", confidence=0.9)
    assert StackOptions.from_dict(o.to_dict()) == o
    # work-only settings do not change the checkpoint key; result settings do
    assert StackOptions(tile_rows=7).checkpoint_key() == StackOptions().checkpoint_key()
    assert StackOptions(confidence=0.9).checkpoint_key() != StackOptions().checkpoint_key()


def test_tile_size_does_not_change_the_result():
    rng = np.random.default_rng(18)
    frames = frames_of(np.dstack([ramp(70, 128)] * 2), 5, rng, sigma=0.01)
    a = measure_stack_nlf(frames, StackOptions(tile_rows=128, min_pixels_per_bin=10))
    b = measure_stack_nlf(frames, StackOptions(tile_rows=9, min_pixels_per_bin=10))
    np.testing.assert_array_equal(a.count, b.count)
    np.testing.assert_allclose(a.sigma, b.sigma, rtol=1e-12)
