"""tools/lab/peers.py: the peers give the same numbers as calling the peers' own code."""

from __future__ import annotations

import builtins

import numpy as np
import pytest
from lab import peers

from camnoise.nlf import bin_centers


@pytest.fixture
def img():
    """A smooth ramp plus white noise of σ = 0.02, quantized to 16 bits."""
    rng = np.random.default_rng(1)
    ramp = np.linspace(0.15, 0.85, 128)[None, :, None] * np.ones((96, 1, 3))
    q = np.round(np.clip(ramp + 0.02 * rng.standard_normal(ramp.shape), 0, 1) * 65535)
    return q.astype(np.uint16)


def test_skimage_equals_estimate_sigma(img):
    pytest.importorskip("pywt", reason="skimage.restoration.estimate_sigma needs PyWavelets")
    from skimage.restoration import estimate_sigma

    res = peers.skimage(img)
    f = img / 65535.0
    want = [estimate_sigma(f[:, :, c], channel_axis=None) for c in range(3)]
    np.testing.assert_allclose(res.sigma, np.repeat(np.asarray(want)[:, None], 256, axis=1),
                               rtol=0, atol=1e-12)
    # Known truth: white noise of σ = 0.02 on a smooth ramp.
    np.testing.assert_allclose(want, 0.02, rtol=0.08)
    # Honestly flagged as one σ: flat, and valid only over the image's intensities.
    assert res.diagnostics["flat"] is True
    assert res.method == "skimage.estimate_sigma"
    x = bin_centers()
    assert res.valid[:, (x > 0.2) & (x < 0.8)].all()
    assert not res.valid[:, (x < 0.08) | (x > 0.92)].any()


def test_colom_buades_equals_ponomarenko(img):
    ponomarenko = pytest.importorskip(
        "ponomarenko", reason="the GPL 'ponomarenko' package is not installed (optional; "
                              "apt-get install libfftw3-dev && pip install ponomarenko)")
    sig = peers.colom_buades(img).sigma
    x = bin_centers()
    f = img / 65535.0
    for c in range(3):
        b, s = ponomarenko.estimate_noise(np.ascontiguousarray(f[:, :, c] * 255.0,
                                                               dtype=np.float32), num_bins=8)
        b, s = np.asarray(b, float) / 255.0, np.asarray(s, float) / 255.0
        ok = np.isfinite(b) & np.isfinite(s) & (s > 0)
        o = np.argsort(b[ok])
        np.testing.assert_allclose(sig[c], np.interp(x, b[ok][o], s[ok][o]), rtol=0, atol=1e-12)
    assert np.median(sig[:, 64:192]) == pytest.approx(0.02, rel=0.2)


def test_colom_buades_without_the_package_gives_the_install_hint(img, monkeypatch):
    real = builtins.__import__

    def no_ponomarenko(name, *a, **k):
        if name == "ponomarenko":
            msg = "No module named 'ponomarenko'"
            raise ImportError(msg)
        return real(name, *a, **k)

    monkeypatch.setattr(builtins, "__import__", no_ponomarenko)
    with pytest.raises(peers.PeerUnavailable, match="pip install ponomarenko") as info:
        peers.colom_buades(img)
    assert "libfftw3-dev" in str(info.value)
    # The benchmarks skip it with that message and keep the others.
    assert "ponomarenko" not in peers.available_peers(["ponomarenko"])


def test_available_peers_run_the_functions(img):
    pytest.importorskip("pywt", reason="skimage.restoration.estimate_sigma needs PyWavelets")
    run = peers.available_peers(["skimage"])["skimage"]
    np.testing.assert_array_equal(run(img).sigma, peers.skimage(img).sigma)
    with pytest.raises(KeyError):
        peers.available_peers(["nope"])
