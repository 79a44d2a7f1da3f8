"""Outside the data: the nearest camera curves (camnoise.single.extrapolate)."""

import numpy as np

from camnoise.single import extrapolate
from camnoise.single.options import EXTRAPOLATIONS


def test_every_extrapolation_option_has_its_method():
    assert tuple(extrapolate.EXTRAPOLATION_METHODS) == EXTRAPOLATIONS


def test_nearest_cameras_recover_a_dictionary_member():
    D = extrapolate.dictionary()
    assert D is not None
    assert D.shape[1] == 256
    truth = 0.77 * D[123]
    valid = np.zeros((2, 256), dtype=bool)
    valid[0, 60:180] = True  # the second channel has no valid bin: it is kept as it is
    sig = np.stack([np.where(valid[0], truth, 0.0), np.full(256, 0.01)])
    out = extrapolate.nearest_cameras(sig, valid, D, n_neighbours=1)
    np.testing.assert_allclose(out[0], truth, rtol=1e-6, atol=1e-9)  # over all 256 bins
    np.testing.assert_array_equal(out[1], sig[1])


def test_nearest_cameras_by_the_dictionary_factors_equal_the_direct_sums():
    D = extrapolate.dictionary()
    rng = np.random.default_rng(5)
    for i in (17, 4000, 7001):
        sig = np.abs(np.stack([D[i], 1.2 * D[i], 0.8 * D[i]])
                     * (1 + 0.1 * rng.standard_normal((3, 256))))
        valid = np.zeros((3, 256), dtype=bool)
        valid[:, 40:170] = True
        valid[2, :100] = False
        fast = extrapolate.nearest_cameras(sig, valid, D)  # through the PCA factors
        direct = extrapolate.nearest_cameras(sig, valid, D.copy())  # any other curves
        np.testing.assert_allclose(fast, direct, rtol=1e-12, atol=1e-15)
