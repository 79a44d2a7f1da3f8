import json

import numpy as np
import pytest

from camnoise.errors import EstimationError, InvalidInputError
from camnoise.nlf import N_BINS, StackNLF, bin_centers
from camnoise.outputs import export

N_FRAMES = 16
COUNT = 4000


def _stack(params, names, *, rng, lo=8, hi=240, saturate_from=None, n_frames=N_FRAMES):
    """Stack with σ̂² drawn from the pooled-variance sampling law around S x + O."""
    x = bin_centers()
    C = len(names)
    sigma = np.full((C, N_BINS), np.nan)
    count = np.zeros((C, N_BINS), np.int64)
    valid = np.zeros((C, N_BINS), bool)
    nu = COUNT * (n_frames - 1)
    for c, (S, O) in enumerate(params):
        v = S * x + O
        if saturate_from is not None:  # variance collapses towards clipping
            v = np.where(x > saturate_from, v * np.exp(-(x - saturate_from) * 40), v)
        vhat = v * rng.chisquare(nu, N_BINS) / nu
        sigma[c, lo:hi] = np.sqrt(vhat[lo:hi])
        count[c, lo:hi] = COUNT
        valid[c, lo:hi] = True
    return StackNLF(
        x,
        sigma,
        sigma * 0.95,
        sigma * 1.05,
        count,
        valid,
        channels=tuple(names),
        n_frames=n_frames,
    )


def _darktable_verify(doc):
    """The checks darktable's dt_noiseprofile_verify makes, in Python."""
    assert doc["version"] == 0
    assert isinstance(doc["noiseprofiles"], list)
    for maker in doc["noiseprofiles"]:
        assert isinstance(maker["maker"], str)
        for model in maker["models"]:
            assert isinstance(model["model"], str)
            for p in model["profiles"]:
                assert {"name", "iso", "a", "b"} <= set(p)
                assert len(p["a"]) == 3
                assert len(p["b"]) == 3
                assert all(isinstance(v, float) for v in p["a"] + p["b"])


def test_fit_recovers_known_line_with_honest_errors(rng):
    S, O = 6.8e-5, 3.7e-7  # the EMVA CCD's photon transfer in normalized units
    st = _stack([(S, O)], ["Y"], rng=rng)
    f = export.fit_variance_line(st)
    assert abs(f.slope - S) < 4 * f.slope_se
    assert abs(f.offset - O) < 4 * f.offset_se
    assert f.slope_se / S < 0.01
    # sampling law: residual ≈ sqrt(2/ν) and χ²_red ≈ 1
    assert f.rel_residual_rms == pytest.approx(np.sqrt(2 / (COUNT * (N_FRAMES - 1))), rel=0.25)
    assert f.chi2_reduced == pytest.approx(1.0, abs=0.35)
    assert f.intensity_range[1] <= 0.9


def test_fit_rejects_saturated_and_sparse_bins(rng):
    S, O = 2e-4, 1e-6
    st = _stack([(S, O)], ["Y"], rng=rng, saturate_from=0.7)
    f = export.fit_variance_line(st, max_intensity=1.0)
    assert f.rejected_bins > 10
    assert f.intensity_range[1] < 0.72
    assert abs(f.slope - S) / S < 0.02
    # defective bins (e.g. a hot region) are rejected as outliers
    sig = np.array(st.sigma)
    sig[0, 100:106] *= 2.0
    bad = StackNLF(
        st.intensity, sig, sig, sig, st.count, st.valid, channels=st.channels, n_frames=st.n_frames
    )
    g = export.fit_variance_line(bad)
    assert g.rejected_bins >= 6
    assert abs(g.slope - S) / S < 0.02
    naive = export.fit_variance_line(bad, clip=np.inf)
    assert naive.rel_residual_rms > 5 * g.rel_residual_rms
    # sparse bins are not used
    with pytest.raises(EstimationError, match="usable bins"):
        export.fit_variance_line(st, min_count=COUNT + 1)


def test_dng_profile_pools_cfa_greens_and_orders_planes(rng):
    params = {"R": (1e-4, 2e-6), "G1": (5e-5, 1e-6), "G2": (5e-5, 1e-6), "B": (8e-5, 1.5e-6)}
    names = ["R", "G1", "G2", "B"]
    st = _stack([params[n] for n in names], names, rng=rng)
    prof = export.dng_noise_profile(st)
    assert [p.plane for p in prof.planes] == ["R", "G", "B"]
    assert prof.planes[1].channels == ("G1", "G2")
    assert prof.planes[1].n_bins > prof.planes[0].n_bins  # both green sites pooled
    vals = prof.tag_values()
    assert len(vals) == 6
    np.testing.assert_allclose(vals[0::2], [1e-4, 5e-5, 8e-5], rtol=0.02)
    np.testing.assert_allclose(vals[1::2], [2e-6, 1e-6, 1.5e-6], rtol=0.25)
    assert len(prof.exiftool_argument().split()) == 6
    d = json.loads(json.dumps(prof.to_dict()))
    assert d["tag_id"] == 51041
    assert d["values"] == list(vals)


def test_dng_offset_never_negative(rng):
    st = _stack([(1e-4, -2e-6)], ["Y"], rng=rng)
    prof = export.dng_noise_profile(st)
    assert prof.planes[0].offset == 0.0
    assert prof.planes[0].offset_clamped
    free = export.fit_variance_line(st)  # darktable keeps the signed value
    assert free.offset < 0


def test_darktable_document_structure(tmp_path, rng):
    st = _stack([(1e-4, 2e-6), (5e-5, 1e-6), (8e-5, 1.5e-6)], ["R", "G", "B"], rng=rng)
    p800 = export.darktable_profile(
        st, maker="Canon", model="EOS 5D", iso=800, comment="camnoise test"
    )
    p100 = export.darktable_profile(st, maker="Canon", model="EOS 5D", iso=100)
    other = export.darktable_profile(st, maker="Nikon", model="D7000", iso=200, name="custom")
    doc = export.darktable_document([p800, p100, other])
    _darktable_verify(doc)
    assert [m["maker"] for m in doc["noiseprofiles"]] == ["Canon", "Nikon"]
    canon = doc["noiseprofiles"][0]["models"][0]
    assert canon["model"] == "EOS 5D"
    assert canon["comment"] == "camnoise test"
    assert [p["iso"] for p in canon["profiles"]] == [100, 800]
    assert canon["profiles"][1]["name"] == "EOS 5D iso 800"
    np.testing.assert_allclose(canon["profiles"][1]["a"], [1e-4, 5e-5, 8e-5], rtol=0.02)
    assert doc["noiseprofiles"][1]["models"][0]["profiles"][0]["name"] == "custom"
    out = export.write_darktable(tmp_path / "noiseprofiles.json", [p800])
    _darktable_verify(json.loads(out.read_text()))


def test_darktable_mono_and_bad_input(rng):
    st = _stack([(1e-4, 2e-6)], ["Y"], rng=rng)
    p = export.darktable_profile(st, maker="Basler", model="acA", iso=100)
    assert p.entry()["a"][0] == p.entry()["a"][1] == p.entry()["a"][2]
    assert "monochrome" in p.notes[0]
    with pytest.raises(InvalidInputError, match="maker and model"):
        export.darktable_profile(st, maker="", model="x", iso=100)
    with pytest.raises(InvalidInputError, match="iso must be a positive"):
        export.darktable_profile(st, maker="a", model="x", iso=-3)
    two = _stack([(1e-4, 2e-6), (1e-4, 2e-6)], ["X1", "X2"], rng=rng)
    with pytest.raises(InvalidInputError, match="need R, G and B"):
        export.darktable_profile(two, maker="a", model="b", iso=100)
    with pytest.raises(InvalidInputError, match="expected a StackNLF"):
        export.fit_variance_line(object())
    with pytest.raises(InvalidInputError, match="unknown channel"):
        export.fit_variance_line(st, ["Q"])


@pytest.mark.skipif(
    __import__("shutil").which("darktable-cli") is None,
    reason="darktable-cli not installed (Debian package 'darktable'); .ci/run installs it",
)
def test_darktable_accepts_what_write_darktable_writes(tmp_path, rng):
    from camnoise.outputs.consumers import darktable_verify

    # RGB profiles at two ISOs of one model, and a monochrome one (a fit repeated for R, G, B)
    st = _stack([(1e-4, 2e-6), (5e-5, 1e-6), (8e-5, 1.5e-6)], ["R", "G", "B"], rng=rng)
    mono = _stack([(1e-4, 2e-6)], ["Y"], rng=rng)
    profiles = [
        export.darktable_profile(st, maker="Canon", model="EOS 5D", iso=iso) for iso in (100, 800)
    ]
    profiles.append(export.darktable_profile(mono, maker="Basler", model="acA", iso=100))
    verdict = darktable_verify(export.write_darktable(tmp_path / "noiseprofiles.json", profiles))
    assert verdict.ok, verdict.log
    assert verdict.n_profiles == 3
