import json

import numpy as np
import pytest

from camnoise.errors import InvalidInputError
from camnoise.nlf import N_BINS, NLF, bin_centers
from camnoise.outputs import repeat
from camnoise.outputs.repeat import repeatability

BLOCK = 16


def _shot(rng, *, a, b, size=192):
    """Piecewise-constant scene (random block intensities) + noise σ² = a I + b."""
    nb = size // BLOCK
    clean = np.kron(rng.uniform(0.1, 0.9, (nb, nb)), np.ones((BLOCK, BLOCK)))
    return clean + np.sqrt(a * clean + b) * rng.standard_normal(clean.shape)


def _block_estimator(image, *, rng=None):
    """A small honest estimator: block means/variances, WLS line in σ², valid on the data range."""
    img = np.asarray(image)
    M, N = (img.shape[0] // BLOCK) * BLOCK, (img.shape[1] // BLOCK) * BLOCK
    blocks = img[:M, :N].reshape(M // BLOCK, BLOCK, N // BLOCK, BLOCK).swapaxes(1, 2)
    blocks = blocks.reshape(-1, BLOCK * BLOCK)
    I, v = blocks.mean(1), blocks.var(1, ddof=1)
    A = np.stack([I, np.ones_like(I)], 1)
    w = 1 / np.maximum(v, 1e-12) ** 2
    coef = np.linalg.solve((A.T * w) @ A, (A.T * w) @ v)
    x = bin_centers()
    sigma = np.sqrt(np.maximum(coef[0] * x + coef[1], 1e-10))
    valid = (x >= I.min()) & (x <= I.max())
    return NLF(x, sigma, valid, method="blocks")


def _nlf(scale=1.0, valid=slice(20, 200)):
    x = bin_centers()
    v = np.zeros(N_BINS, bool)
    v[valid] = True
    return NLF(x, scale * (0.01 + 0.02 * x), v)


def test_distance_on_shared_bins_only():
    a = _nlf(1.0, slice(0, 100))
    b = _nlf(1.1, slice(50, 256))
    rms, rel, n = repeat.nlf_distance(a, b)
    assert n == 50
    x = bin_centers()[50:100]
    assert rms == pytest.approx(np.sqrt(np.mean((0.1 * (0.01 + 0.02 * x)) ** 2)))
    assert rel == pytest.approx(0.1 / 1.05)
    assert np.isnan(repeat.nlf_distance(a, _nlf(1.0, slice(200, 256)))[0])
    with pytest.raises(InvalidInputError, match="channels"):
        repeat.nlf_distance(a, NLF(a.intensity, np.stack([a.sigma[0]] * 3), np.stack(
            [a.valid[0]] * 3), channels=("R", "G", "B")))


def test_verdict_finds_the_shot_from_another_camera():
    nlfs = [_nlf(1.0), _nlf(1.01), _nlf(0.99), _nlf(1.3)]
    rep = repeat.repeatability(nlfs, labels=["a", "b", "c", "odd"], threshold=0.05)
    assert rep.outliers == (3,)
    assert rep.verdict == "inconsistent"
    assert set(rep.disagreeing_pairs) == {(0, 3), (1, 3), (2, 3)}
    assert rep.relative[0, 1] == pytest.approx(0.01 / 1.005, rel=1e-6)
    assert rep.relative[1, 0] == rep.relative[0, 1]
    ok = repeat.repeatability(nlfs[:3], threshold=0.05)
    assert ok.verdict == "consistent"
    assert ok.outliers == ()
    two = repeat.repeatability([_nlf(1.0), _nlf(1.3)], threshold=0.05)
    assert two.verdict == "inconsistent"
    assert two.outliers == ()  # with two shots one cannot say which
    none = repeat.repeatability([_nlf(1.0, slice(0, 10)), _nlf(1.0, slice(100, 110))],
                                threshold=0.05)
    assert none.verdict == "insufficient"


def test_threshold_from_reference_and_errors():
    ref = [0.02, 0.04, 0.08, np.nan]
    rep = repeat.repeatability([_nlf(), _nlf()], reference=ref, quantile=0.5)
    # median prediction bound of log-normal draws = geometric mean
    assert rep.threshold == pytest.approx(0.04 / np.sqrt(2))
    assert "split-half" in rep.threshold_source
    assert rep.reference.shape == (3,)
    hi = repeat.repeatability([_nlf(), _nlf()], reference=ref, quantile=0.95)
    assert hi.threshold > 0.08 / np.sqrt(2)  # beyond the largest of 3 references
    with pytest.raises(InvalidInputError, match="needs a threshold"):
        repeat.repeatability([_nlf(), _nlf()])
    with pytest.raises(InvalidInputError, match="at least 3"):
        repeat.repeatability([_nlf(), _nlf()], reference=[0.1, 0.2])
    with pytest.raises(InvalidInputError, match="labels"):
        repeat.repeatability([_nlf(), _nlf()], labels=["x"], threshold=0.1)
    with pytest.raises(InvalidInputError, match="at least two"):
        repeat.repeatability_from_images([np.zeros((8, 8))], estimate=_block_estimator)
    d = json.loads(json.dumps(rep.to_dict(), allow_nan=False))
    assert d["verdict"] == "consistent"
    assert len(d["nlfs"]) == 2


@pytest.mark.parametrize("n_shots", [4, 6])  # split-half and leave-one-out references
def test_threshold_calibration_on_same_camera(n_shots):
    # 15 repetitions: each shot's 95% bound is exceeded by its pairs rarely (~5%).
    rng = np.random.default_rng(20261213)
    exceed = []
    for t in range(15):
        shots = [_shot(rng, a=4e-4, b=1e-5, size=128) for _ in range(n_shots)]
        r = repeat.repeatability_from_images(shots, estimate=_block_estimator, rng=t)
        for i in range(n_shots):
            d = np.delete(r.relative[i], i)
            exceed.append(np.mean(d > r.thresholds[i]))
    assert np.mean(exceed) < 0.12


def test_leave_one_out_thresholds_exclude_the_shot():
    rng = np.random.default_rng(3)
    nlfs = [_nlf(1.0 + 0.02 * rng.standard_normal()) for _ in range(5)] + [_nlf(2.0)]
    rep = repeat.repeatability(nlfs)
    assert rep.outliers == (5,)
    assert rep.verdict == "inconsistent"
    others = rep.relative[:5, :5][np.triu_indices(5, 1)]
    # the odd shot is judged by the distances among the five that agree (4 dof) ...
    assert rep.thresholds[5] == pytest.approx(
        repeat._prediction_bound(others, 0.95, n_independent=4))
    # ... and each of those by the distances among the other four, never the odd one's
    loo = rep.relative[1:5, 1:5][np.triu_indices(4, 1)]
    assert rep.thresholds[0] == pytest.approx(
        repeat._prediction_bound(loo, 0.95, n_independent=3))
    assert set(rep.disagreeing_pairs) == {(i, 5) for i in range(5)}


def test_same_camera_consistent_other_camera_flagged():
    rng = np.random.default_rng(7312)
    same = [_shot(rng, a=4e-4, b=1e-5) for _ in range(5)]
    before = [s.copy() for s in same]
    rep = repeat.repeatability_from_images(same, estimate=_block_estimator, rng=1)
    assert rep.verdict == "consistent"
    assert rep.reference.size == 0  # five shots: leave-one-out, no halves needed
    assert "the shot judged and the odd ones left out" in rep.threshold_source
    four = repeat.repeatability_from_images(same[:4], estimate=_block_estimator, rng=1)
    assert four.reference.size == 8  # two splits per image
    assert four.verdict == "consistent"
    for s, t in zip(same, before, strict=True):
        np.testing.assert_array_equal(s, t)  # inputs untouched
    iu = np.triu_indices(5, 1)
    assert np.all(rep.relative[iu] <= rep.threshold)
    # A different camera (noise variance ×1.7) is found.
    odd = _shot(rng, a=6.8e-4, b=1.7e-5)
    rep2 = repeat.repeatability_from_images([*same[:4], odd], estimate=_block_estimator, rng=1,
                                            labels=["s0", "s1", "s2", "s3", "odd"])
    assert rep2.outliers == (4,)
    assert rep2.verdict == "inconsistent"
    # Deterministic for a given seed.
    again = repeat.repeatability_from_images(same, estimate=_block_estimator, rng=1)
    np.testing.assert_array_equal(again.relative, rep.relative)


def test_split_skips_halves_that_cannot_be_estimated():
    from camnoise.errors import EstimationError

    calls = []

    def flaky(image, *, rng=None):
        calls.append(image.shape)
        if image.shape[0] < image.shape[1] // 2 + 8:  # top/bottom halves fail
            msg = "too few segments"
            raise EstimationError(msg)
        return _block_estimator(image)

    img = _shot(np.random.default_rng(1), a=4e-4, b=1e-5, size=192)
    d = repeat.split_half_distances(img, estimate=flaky)
    assert len(d) == 1  # only the left/right split
    assert len(calls) == 3


def test_images_go_to_repeatability_from_images_and_the_error_says_so(rng):
    shots = [_shot(rng, a=0.002, b=1e-4) for _ in range(3)]
    with pytest.raises(InvalidInputError, match=r"one NLF per shot.*got ndarray.*from_images"):
        repeat.repeatability([_nlf(), shots[0]], threshold=0.3)
    from camnoise.io.readers import Frame

    frames = [Frame(s.astype(np.float32), 0.0, 1.0, {}) for s in shots]
    with pytest.raises(InvalidInputError, match="needs a threshold"):  # 3 shots, no halves
        repeat.repeatability_from_images(frames, estimate=_block_estimator, splits=())
    rep = repeat.repeatability_from_images(frames, estimate=_block_estimator)
    assert len(rep.nlfs) == 3  # the halves' reference gives the threshold


def test_a_check_that_cannot_fail_gives_no_verdict():
    # Six shots whose curves scatter by factors of up to 3: the leave-one-out thresholds
    # then exceed 50 %, and "consistent" would pass almost anything.
    scales = [1.0, 1.6, 0.6, 2.2, 0.8, 3.0]
    rep = repeat.repeatability([_nlf(s) for s in scales])
    assert rep.verdict == "insufficient"
    assert any("no shot could fail" in r for r in rep.reasons)
    assert float(np.max(rep.thresholds)) > 0.5
    tight = repeat.repeatability([_nlf(1 + 0.01 * k) for k in range(6)])
    assert tight.verdict == "consistent"
    assert any("threshold" in r for r in tight.reasons)
    from camnoise.outputs import report

    text = report.result_section(rep, "R", figures=False).table
    assert "why: thresholds" in text


def test_repeatability_round_trips_through_json():
    rep = repeat.repeatability([_nlf(1.0), _nlf(1.02), _nlf(0.99)], threshold=0.1)
    back = repeat.Repeatability.from_dict(json.loads(json.dumps(rep.to_dict())))
    assert back.labels == rep.labels
    assert back.verdict == rep.verdict
    np.testing.assert_array_equal(back.relative, rep.relative)
    assert len(back.nlfs) == 3
    np.testing.assert_array_equal(back.nlfs[1].sigma, rep.nlfs[1].sigma)


def test_matrices_and_leave_one_out_equal_their_pairwise_definitions():
    """The O(n²) distances and thresholds equal the pair-by-pair, shot-by-shot ones."""
    rng = np.random.default_rng(11)
    x = bin_centers()
    nlfs = []
    for _ in range(9):
        scale = rng.uniform(0.7, 1.3)
        sigma = (0.01 + 0.02 * x) * scale * (1 + 0.05 * rng.standard_normal(N_BINS))
        valid = np.zeros(N_BINS, bool)
        lo = int(rng.integers(0, 120))
        valid[lo:lo + int(rng.integers(4, 200))] = True
        nlfs.append(NLF(x, sigma, valid))
    r = repeatability(nlfs, quantile=0.9)
    n = len(nlfs)
    for i in range(n):
        for j in range(n):
            want = (0.0, 0.0, int(nlfs[i].valid.sum())) if i == j else \
                repeat.nlf_distance(nlfs[i], nlfs[j])
            np.testing.assert_allclose([r.rms[i, j], r.relative[i, j]], want[:2], rtol=1e-12)
            assert r.n_bins[i, j] == want[2]
    _thr, core = repeat.consensus_thresholds(r.relative, 0.9)
    for i in range(n):
        others = [j for j in range(n) if core[j] and j != i]
        loo = [r.relative[j, k] for j in others for k in others
               if j < k and np.isfinite(r.relative[j, k])]
        want = repeat._prediction_bound(np.array(loo), 0.9, n_independent=len(others) - 1)
        assert r.thresholds[i] == pytest.approx(want, rel=1e-10)


def test_a_far_shot_never_joins_the_core():
    # Four shots 3-9 % apart and one 100 % off: with four core shots the strict bound
    # has two degrees of freedom and is wide enough to admit it; the cap keeps it out.
    from camnoise.outputs.repeat import consensus_thresholds

    rel = np.array([[0.0, 0.052, 0.093, 0.048, 1.026],
                    [0.052, 0.0, 0.068, 0.034, 1.036],
                    [0.093, 0.068, 0.0, 0.03, 1.057],
                    [0.048, 0.034, 0.03, 0.0, 1.002],
                    [1.026, 1.036, 1.057, 1.002, 0.0]])
    assert consensus_thresholds(rel, 0.95)[1].all()  # uncapped: the odd shot gets in
    thr, core = consensus_thresholds(rel, 0.95, cap=0.5)
    assert core.tolist() == [True, True, True, True, False]
    assert np.all(thr[:4] < 0.5)
    assert thr[4] < 1.0
