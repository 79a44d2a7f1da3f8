"""darktable and DNG documents, and the one profile fit every command uses."""

import json

import numpy as np
import pytest

from camnoise.errors import EstimationError, InvalidInputError
from camnoise.io import Frame
from camnoise.outputs import export
from camnoise.outputs.profile import camera_profile, stack_profile
from camnoise.stacks.measure import measure_stack_nlf
from camnoise.stacks.options import StackOptions
from camnoise.stacks.ptc import fit_colours, photon_transfer_points, stack_points

BLACK, WHITE = 512, 16383
PLANES = ("R", "G1", "G2", "B")


def _ramp_stack(gain, read_noise, *, rng, n_frames=8, shape=(64, 256), top=0.8,
                channels=PLANES):
    """A raw stack of a horizontal ramp (4 CFA planes, black 512): σ² = a·x + b above black."""
    g = np.random.default_rng(rng)
    fs = WHITE - BLACK
    level = np.linspace(0.005, top, shape[1])[None, :, None] * fs  # DN above black
    K = np.asarray(gain, np.float64)[: len(channels)]
    rn = np.asarray(read_noise, np.float64)[: len(channels)]
    frames = []
    for _ in range(n_frames):
        x = BLACK + level + g.standard_normal((*shape, len(channels))) * np.sqrt(
            K * level + rn**2)
        data = np.clip(np.rint(x), 0, WHITE).astype(np.uint16)
        meta = {"channels": channels, "clip_low": 0, "clip_high": WHITE,
                "black_level": BLACK, "white_level": WHITE}
        frames.append(Frame(data, float(BLACK), 1.0 / fs, meta))
    st = measure_stack_nlf(frames, StackOptions(drift="none"))
    a = K / fs
    b = (rn**2 + 1 / 12) / fs**2
    return st, a, b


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


def test_a_raw_stack_profile_recovers_a_and_b_above_black():
    # Item 1: the offset is the variance at black (raw code 512 here), not at raw code 0.
    st, a, b = _ramp_stack((0.5, 0.45, 0.45, 0.6), (6.0, 5.0, 5.0, 7.0), rng=3)
    prof = stack_profile(st, iso=200, maker="Acme", model="X1")
    fits = prof.fits[200.0]
    assert list(fits) == ["R", "G", "B"]
    for f, ai, bi in zip(fits.values(), a[[0, 1, 3]], b[[0, 1, 3]], strict=True):
        assert abs(f.a - ai) < 4 * f.a_se + 0.01 * ai, (f.plane, f.a, ai)
        assert abs(f.b - bi) < 4 * f.b_se + 0.05 * bi, (f.plane, f.b, bi)
    # the same fit as a series' (photon_transfer_points + fit_colours), number for number
    again = fit_colours(photon_transfer_points([st]), iso=200.0)
    assert [(f.a, f.b) for f in again.values()] == [(f.a, f.b) for f in fits.values()]
    # both greens pooled into G
    assert fits["G"].n_points > fits["R"].n_points
    vals = prof.dng[200.0].tag_values()
    assert len(vals) == 6
    assert vals == (fits["R"].a, fits["R"].b, fits["G"].a, fits["G"].b, fits["B"].a,
                    fits["B"].b)


def test_stack_points_round_trip_through_the_stack_json():
    st, _a, _b = _ramp_stack((0.5,), (6.0,), rng=4, channels=("Y",))
    pts = stack_points(st)["Y"]
    from camnoise.nlf import StackNLF

    back = StackNLF.from_dict(json.loads(json.dumps(st.to_dict())))
    np.testing.assert_array_equal(stack_points(back)["Y"].x, pts.x)


def test_dng_document_per_iso_and_offset_never_negative():
    st, _a, _b = _ramp_stack((0.5, 0.5, 0.5, 0.5), (0.3, 0.3, 0.3, 0.3), rng=5)
    fits = fit_colours(stack_points(st), iso=100.0)
    neg = {k: type(f)(**{**f.__dict__, "b": -abs(f.b)}) for k, f in fits.items()}
    prof = camera_profile({100.0: fits, 800.0: neg}, maker="Acme", model="X1")
    doc = json.loads(json.dumps(prof.dng_document()))
    assert doc["tag_id"] == 51041
    assert doc["camera"] == {"maker": "Acme", "model": "X1"}
    assert [p["iso"] for p in doc["profiles"]] == [100, 800]
    assert doc["profiles"][0]["planes"] == ["R", "G", "B"]
    assert doc["profiles"][0]["values"] == list(prof.dng[100.0].tag_values())
    assert doc["profiles"][1]["values"][1::2] == [0.0, 0.0, 0.0]  # DNG: O clamped at 0
    assert all(p.offset_clamped for p in prof.dng[800.0].planes)
    assert prof.darktable[1].entry()["b"][0] < 0  # darktable keeps the signed value
    # without a camera only the DNG profile exists
    anon = camera_profile({None: fits})
    assert anon.darktable == ()
    assert anon.dng_document()["profiles"][0]["iso"] is None
    with pytest.raises(InvalidInputError, match="maker and model"):
        anon.darktable_document()


def test_darktable_document_structure(tmp_path):
    st, _a, _b = _ramp_stack((0.5, 0.45, 0.45, 0.6), (6.0, 5.0, 5.0, 7.0), rng=6)
    p = stack_profile(st, iso=800, maker="Canon", model="EOS 5D", comment="camnoise test")
    p100 = stack_profile(st, iso=100, maker="Canon", model="EOS 5D")
    other = stack_profile(st, iso=200, maker="Nikon", model="D7000")
    doc = export.darktable_document([*p.darktable, *p100.darktable, *other.darktable])
    _darktable_verify(doc)
    assert [m["maker"] for m in doc["noiseprofiles"]] == ["Canon", "Nikon"]
    canon = doc["noiseprofiles"][0]["models"][0]
    assert canon["model"] == "EOS 5D"
    assert canon["comment"] == "camnoise test"
    assert [q["iso"] for q in canon["profiles"]] == [100, 800]
    assert canon["profiles"][1]["name"] == "EOS 5D iso 800"
    out = export.write_darktable(tmp_path / "noiseprofiles.json", p.darktable)
    _darktable_verify(json.loads(out.read_text()))


def test_mono_profile_and_bad_input():
    st, _a, _b = _ramp_stack((0.5,), (6.0,), rng=7, channels=("Y",))
    p = stack_profile(st, iso=100, maker="Basler", model="acA")
    e = p.darktable[0].entry()
    assert e["a"][0] == e["a"][1] == e["a"][2]
    assert "monochrome" in p.darktable[0].notes[0]
    assert len(p.dng[100.0].tag_values()) == 2
    with pytest.raises(InvalidInputError, match="expected a StackNLF"):
        stack_points(object())
    two, _a, _b = _ramp_stack((0.5, 0.5), (6.0, 6.0), rng=8, channels=("X1", "X2"))
    with pytest.raises(InvalidInputError, match="expected R, G, B or one channel"):
        stack_profile(two, iso=100, maker="a", model="b")
    flat, _a, _b = _ramp_stack((0.5,), (6.0,), rng=9, channels=("Y",), shape=(32, 4),
                               top=0.006)
    with pytest.raises(EstimationError, match="need at least 3"):
        stack_profile(flat, iso=100)


@pytest.mark.skipif(
    __import__("shutil").which("darktable-cli") is None,
    reason="darktable-cli not installed (Debian package 'darktable'); .ci/run installs it",
)
def test_darktable_accepts_what_write_darktable_writes(tmp_path):
    from camnoise.outputs.consumers import darktable_verify

    # RGB profiles at two ISOs of one model, and a monochrome one (a fit repeated for R, G, B)
    st, _a, _b = _ramp_stack((0.5, 0.45, 0.45, 0.6), (6.0, 5.0, 5.0, 7.0), rng=10)
    mono, _a, _b = _ramp_stack((0.5,), (6.0,), rng=11, channels=("Y",))
    profiles = [*stack_profile(st, iso=100, maker="Canon", model="EOS 5D").darktable,
                *stack_profile(st, iso=800, maker="Canon", model="EOS 5D").darktable,
                *stack_profile(mono, iso=100, maker="Basler", model="acA").darktable]
    verdict = darktable_verify(export.write_darktable(tmp_path / "noiseprofiles.json", profiles))
    assert verdict.ok, verdict.log
    assert verdict.n_profiles == 3
