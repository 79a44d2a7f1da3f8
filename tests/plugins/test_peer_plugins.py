"""The peers as estimator plugins: the same numbers as calling the peers' own code."""

from __future__ import annotations

import numpy as np
import pytest
from plugin_cases import noisy_png, run_cli, run_json

from camnoise import plugins
from camnoise.nlf import bin_centers


@pytest.fixture
def png(tmp_path):
    p = tmp_path / "ramp.png"
    return p, noisy_png(p, sigma=0.02)


def test_skimage_cli_json_equals_estimate_sigma(png):
    pytest.importorskip("pywt", reason="skimage.restoration.estimate_sigma needs PyWavelets")
    from skimage.restoration import estimate_sigma

    path, img = png
    doc = run_json("estimate", "--method", "skimage", str(path), "--no-write")
    res = doc["result"]
    want = [estimate_sigma(img[:, :, c], channel_axis=None) for c in range(3)]
    sig = np.asarray(res["sigma"])
    np.testing.assert_allclose(sig, np.repeat(np.asarray(want)[:, None], 256, axis=1),
                               rtol=0, atol=1e-12)
    # Known truth: white noise of σ = 0.02 on a smooth ramp.
    np.testing.assert_allclose(want, 0.02, rtol=0.08)
    # Honestly flagged as one σ: flat, and valid only over the image's intensities.
    assert res["diagnostics"]["flat"] is True
    valid = np.asarray(res["valid"])
    x = bin_centers()
    assert valid[:, (x > 0.2) & (x < 0.8)].all()
    assert not valid[:, (x < 0.08) | (x > 0.92)].any()


def test_colom_buades_cli_json_equals_ponomarenko(png):
    ponomarenko = pytest.importorskip(
        "ponomarenko", reason="the GPL 'ponomarenko' package is not installed (optional; "
                              "apt-get install libfftw3-dev && pip install ponomarenko)")
    path, img = png
    doc = run_json("estimate", "--method", "colom-buades", str(path), "--no-write")
    sig = np.asarray(doc["result"]["sigma"])
    x = bin_centers()
    for c in range(3):
        b, s = ponomarenko.estimate_noise(np.ascontiguousarray(img[:, :, c] * 255.0,
                                                               dtype=np.float32), num_bins=8)
        b, s = np.asarray(b, float) / 255.0, np.asarray(s, float) / 255.0
        ok = np.isfinite(b) & np.isfinite(s) & (s > 0)
        o = np.argsort(b[ok])
        np.testing.assert_allclose(sig[c], np.interp(x, b[ok][o], s[ok][o]), rtol=0, atol=1e-12)
    assert np.median(sig[:, 64:192]) == pytest.approx(0.02, rel=0.2)


def test_colom_buades_without_the_package_gives_the_install_hint(png, monkeypatch):
    import builtins

    real = builtins.__import__

    def no_ponomarenko(name, *a, **k):
        if name == "ponomarenko":
            msg = "No module named 'ponomarenko'"
            raise ImportError(msg)
        return real(name, *a, **k)

    monkeypatch.setattr(builtins, "__import__", no_ponomarenko)
    rc, _, err = run_cli("estimate", "--method", "colom-buades", str(png[0]), "--no-write")
    assert rc == 1
    assert "pip install ponomarenko" in err
    assert "libfftw3-dev" in err
    assert len(err.strip().splitlines()) == 1


def test_tools_peers_run_through_the_plugins(png):
    import importlib.util
    from pathlib import Path

    pytest.importorskip("pywt", reason="skimage.restoration.estimate_sigma needs PyWavelets")
    tools = Path(__file__).resolve().parents[2] / "tools" / "_peers.py"
    spec = importlib.util.spec_from_file_location("_peers_under_test", tools)
    assert spec is not None
    assert spec.loader is not None
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    img = png[1]
    a = mod.peer_nlf("skimage", img)
    b = plugins.run_estimator("skimage", img)
    np.testing.assert_array_equal(a.sigma, b.sigma)


def test_repeatability_and_compare_take_method(tmp_path):
    pytest.importorskip("pywt", reason="skimage.restoration.estimate_sigma needs PyWavelets")
    a, b = tmp_path / "a.png", tmp_path / "b.png"
    img_a = noisy_png(a, seed=2)
    noisy_png(b, seed=3)
    rep = run_json("repeatability", "--method", "skimage", str(a), str(b), "--threshold", "0.5",
                   "--no-write")["result"]
    assert [n["method"] for n in rep["nlfs"]] == ["skimage.estimate_sigma"] * 2
    assert rep["verdict"] == "consistent"
    want = plugins.run_estimator("skimage", img_a)
    np.testing.assert_allclose(rep["nlfs"][0]["sigma"], want.sigma, rtol=0, atol=1e-12)
    # compare against a saved known NLF: the estimate is the skimage plugin's.
    from camnoise.outputs import report

    ref = tmp_path / "truth.json"
    report.write_json(ref, report.make_document("estimate", want, inputs=[], command=[],
                                                method="truth"))
    rc, out, err = run_cli("compare", "--method", "skimage", str(a), str(ref), "--no-write",
                           "--json")
    assert rc == 0, err
    assert "skimage.estimate_sigma" in out
