"""Photon transfer from a series of stacks, against simulated cameras of known gain and noise."""

from __future__ import annotations

import math

import numpy as np
import pytest
from lab.synthetic import RawCamera, photon_transfer_series

from camnoise.errors import EstimationError
from camnoise.stacks.ptc import PTCPoints, fit_photon_transfer, linearity_error
from camnoise.stacks.series import measure_series

CAMERA = RawCamera(gain=(0.45, 0.5, 0.5, 0.55), read_noise=(3.0, 2.8, 2.8, 3.2))
LEVELS = tuple(float(v) for v in np.geomspace(0.005, 1.2, 10))


def test_series_recovers_gain_and_read_noise_within_intervals():
    # 10 exposure steps (the last ones clip) x 3 ISOs, 3 seeds: 36 plane fits, 72 intervals.
    inside = []
    for seed in (1, 2, 3):
        stacks, cams = photon_transfer_series(
            CAMERA, levels=LEVELS, n_frames=4, plane_shape=(16, 16), rng=seed
        )
        res = measure_series(stacks)
        assert res.isos == (100.0, 400.0, 1600.0)
        for iso in res.isos:
            a, b = cams[iso].line()
            for i, fit in enumerate(res.planes[iso].values()):
                (a0, a1), (b0, b1) = fit.intervals(0.95)
                inside += [a0 <= a[i] <= a1, b0 <= b[i] <= b1]
                assert fit.a == pytest.approx(a[i], rel=0.1)
                assert fit.fit_range[1] <= 0.7 * fit.saturation + 1e-12
        # the saturated steps are noted, not fitted
        assert any("valid=False" in n for n in res.notes)
    assert np.mean(inside) >= 0.85, np.mean(inside)


def test_colour_fits_pool_the_two_greens():
    stacks, cams = photon_transfer_series(
        CAMERA, isos=(200.0,), levels=LEVELS, n_frames=4, plane_shape=(16, 16), rng=4
    )
    res = measure_series(stacks)
    assert set(res.colours[200.0]) == {"R", "G", "B"}
    g = res.colours[200.0]["G"]
    assert g.n_points == res.planes[200.0]["G1"].n_points + res.planes[200.0]["G2"].n_points
    a, _b = cams[200.0].line()
    assert g.a == pytest.approx(a[1], rel=0.05)
    c = res.curves()
    assert c["G"]["iso"] == [200.0]
    assert res.to_dict()["curves"]["R"]["a"] == [res.colours[200.0]["R"].a]


def test_fit_range_stops_below_70_percent_of_saturation():
    # A variance that collapses above 0.8 (clipping): those points and the ones above 0.56
    # must not enter the fit, which then recovers the line exactly.
    x = np.linspace(0.01, 0.95, 40)
    var = 2e-4 * x + 1e-6
    var[x > 0.8] *= np.linspace(0.7, 0.1, int((x > 0.8).sum()))
    pts = PTCPoints(x, var, np.full(x.size, 1e5), np.full(x.size, np.nan), np.zeros(x.size))
    f = fit_photon_transfer(pts, plane="Y")
    assert f.saturated
    assert f.saturation == pytest.approx(0.8, abs=0.03)
    assert f.fit_range[1] <= 0.7 * f.saturation
    assert f.a == pytest.approx(2e-4, rel=1e-9)
    assert f.b == pytest.approx(1e-6, rel=1e-6)
    with pytest.raises(EstimationError, match="need at least 3"):
        fit_photon_transfer(PTCPoints(x[:2], var[:2], np.ones(2), np.full(2, np.nan), np.zeros(2)))


def test_linearity_error_is_half_the_spread_of_deviations():
    t = np.array([1.0, 2.0, 4.0, 8.0, 16.0])
    assert linearity_error(0.05 * t, t, 1.0)[0] == pytest.approx(0.0, abs=1e-12)
    mu = 0.05 * t * np.array([1.0, 1.0, 1.02, 1.0, 1.0])  # one point 2 % high
    le, dev = linearity_error(mu, t, 1.0)
    assert le == pytest.approx((dev.max() - dev.min()) / 2)
    assert 0.9 < le < 1.1


@pytest.mark.shared_data
def test_emva_profile_sigma_at_black_equals_dark_noise(shared_data):
    # The DNG offset: with the dark offset subtracted and each step at its own mean,
    # the profile's σ at black is the measured σ_y.dark (within 2 %).
    from camnoise.stacks.emva import measure_emva

    d = shared_data / "stacks" / "EMVA1288_ReferenceSet_001_CCD_12Bit" / "EMVA1288_Data.txt"
    r = measure_emva(d, spatial=False)
    fit = fit_photon_transfer(r.photon_transfer_points(), plane="Y")
    fs = r.full_scale - r.dark_offset
    assert math.sqrt(fit.b) * fs == pytest.approx(r.sigma_y_dark, rel=0.02)
    assert fit.a * fs == pytest.approx(r.K, rel=0.03)
