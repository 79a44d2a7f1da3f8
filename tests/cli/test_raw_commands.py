"""``estimate/posterior --raw-mode cfa`` and ``profile RAW...``: a sensor's own noise profile.

darktable (``darktable-cli --noiseprofiles FILE -d control``) must accept the profile
written from one raw photo and exiftool read its DNG ``NoiseProfile`` back; both skip
with a reason when not installed.
"""

from __future__ import annotations

import io
import json
from collections import namedtuple

import cv2
import numpy as np
import pytest
from lab.rawscenes import make_raw

import camnoise
from camnoise.cli import main
from camnoise.io.readers import _masked_pixels
from camnoise.outputs.consumers import find_tool, read_dng_noise_profile
from camnoise.outputs.rawprofile import raw_profile

needs_consumers = pytest.mark.skipif(
    find_tool("darktable-cli") is None or find_tool("exiftool") is None,
    reason="darktable-cli and exiftool needed (Debian packages 'darktable', "
           "'libimage-exiftool-perl'); .ci/run installs them",
)


def run(*argv):
    out, err = io.StringIO(), io.StringIO()
    code = main(list(argv), stdout=out, stderr=err)
    return code, out.getvalue(), err.getvalue()


def sensor_png(path, a=1e-4, b=1e-7, rng=0):
    """A 16-bit monochrome sensor frame (no black offset) of a log ramp with σ² = a x + b."""
    g = np.random.default_rng(rng)
    x = np.exp(np.linspace(np.log(2e-3), np.log(0.8), 512))[None, :] * np.ones((256, 1))
    v = g.poisson(x / a) * a + np.sqrt(b) * g.standard_normal(x.shape)
    cv2.imwrite(str(path), np.clip(np.round(v * 65535), 0, 65535).astype(np.uint16))
    return a, b + 1 / (12 * 65535.0**2)


@pytest.mark.parametrize("command", ["estimate", "posterior"])
def test_raw_mode_cfa_fits_the_sensor_model(tmp_path, command):
    a, _ = sensor_png(tmp_path / "frame.png")
    code, out, _ = run(command, str(tmp_path / "frame.png"), "--raw-mode", "cfa", "--json",
                       "--no-write")
    assert code == 0
    doc = json.loads(out)
    nlf = doc["result"]["map"] if command == "posterior" else doc["result"]
    raw = (doc["result"]["diagnostics"]["raw"] if command == "posterior"
           else nlf["params"]["raw"])
    assert nlf["method"] == "poisson-gaussian"
    assert raw["interval_method"] == "laplace"
    v = raw["colours"]["Y"]
    assert v["a"] == pytest.approx(a, rel=0.05)
    assert v["a_interval"][0] < a < v["a_interval"][1]
    code, text, _ = run(command, str(tmp_path / "frame.png"), "--raw-mode", "cfa", "--no-write")
    assert code == 0
    assert "sensor noise profile" in text
    assert "blocks" in text
    # the default still develops: the PCA prior's estimate of the picture
    code, out, _ = run("estimate", str(tmp_path / "frame.png"), "--json", "--no-write")
    assert json.loads(out)["result"]["method"] == "liu2006"


def test_profile_of_raw_shots_combines_and_names_the_odd_one():
    scene = np.exp(np.linspace(np.log(1e-3), 0, 576))[None, :, None] * np.ones((384, 1, 3))
    shots = []
    for k, sqrt_a in enumerate((0.01, 0.01, 0.01, 0.013)):  # the last at another gain
        nlf = camnoise.estimate_nlf(make_raw(scene, sqrt_a=sqrt_a, sqrt_b=0.0003, bits=14,
                                             rng=40 + k).frame)
        shots.append((f"shot{k}", 400.0, nlf.fit, nlf.params["raw"]))
    profile, per_iso = raw_profile(shots, maker="Sim", model="Raw 1")
    assert per_iso["400"]["disagree"] == ["shot3"]
    _, three = raw_profile(shots[:3], maker="Sim", model="Raw 1")
    assert three["400"]["disagree"] == []
    comb = three["400"]["combined"]["colours"]["G"]
    own = shots[0][3]["colours"]["G"]
    assert comb["a"] == pytest.approx(1e-4, rel=0.03)
    assert np.diff(comb["a_interval"]) < np.diff(own["a_interval"])
    entry = profile.darktable_document()["noiseprofiles"][0]["models"][0]["profiles"][0]
    assert entry["iso"] == 400
    assert len(entry["a"]) == 3


@needs_consumers
def test_profile_from_one_dng_is_read_by_darktable_and_exiftool(shared_data, tmp_path):
    dng = shared_data / "raw" / "Blackmagic.dng"
    code, out, err = run("profile", str(dng), "--iso", "400", "--check", "--json", "--out",
                         str(tmp_path))
    assert code == 0, err
    doc = json.loads(out)
    assert doc["darktable"]["ok"]
    assert doc["darktable"]["n_profiles"] == 1
    raw = doc["iso"]["400"]["combined"]["colours"]
    tag = read_dng_noise_profile(tmp_path / "Blackmagic.iso400.dng")
    assert tag == pytest.approx([v for c in "RGB" for v in (raw[c]["a"], max(raw[c]["b"], 0))],
                                rel=1e-6)
    saved = json.loads((tmp_path / "noiseprofiles.json").read_text())
    assert saved["noiseprofiles"][0]["maker"] == "Blackmagic"  # from UniqueCameraModel


def test_profile_needs_an_iso(shared_data, tmp_path):
    code, _, err = run("profile", str(shared_data / "raw" / "Blackmagic.dng"), "--no-write")
    assert code == 1
    assert "pass --iso" in err


def test_masked_margins_per_site():
    Sizes = namedtuple("Sizes", "top_margin left_margin height width")
    full = np.zeros((40, 600), dtype=np.uint16)
    full[:, :100] = np.tile([[10, 20], [30, 40]], (20, 50))  # 100 masked columns, 2x2 sites
    m = _masked_pixels(full, Sizes(0, 100, 40, 500))
    assert m["mean"] == [10.0, 20.0, 30.0, 40.0]
    assert m["n"] == [1000] * 4
    assert m["var"] == [0.0] * 4
    assert _masked_pixels(full, Sizes(0, 0, 40, 600)) is None
