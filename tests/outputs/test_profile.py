"""Camera profiles from a photon-transfer series, checked by the programs that read them.

darktable (``darktable-cli --noiseprofiles FILE -d control``) must accept every
``noiseprofiles.json`` written here, and exiftool must read the DNG
``NoiseProfile`` tag back; both skip with a reason when not installed
(Debian packages ``darktable`` and ``libimage-exiftool-perl``).
"""

from __future__ import annotations

import hashlib
import json

import numpy as np
import pytest
from lab.synthetic import RawCamera, photon_transfer_series

from camnoise.errors import InvalidInputError
from camnoise.outputs.consumers import (
    darktable_verify,
    find_tool,
    read_dng_noise_profile,
    write_dng_noise_profile,
)
from camnoise.outputs.profile import camera_profile, write_camera_profile
from camnoise.stacks.ptc import PhotonTransferFit
from camnoise.stacks.series import measure_series

needs_darktable = pytest.mark.skipif(
    find_tool("darktable-cli") is None,
    reason="darktable-cli not installed (Debian package 'darktable'); .ci/run installs it",
)
needs_exiftool = pytest.mark.skipif(
    find_tool("exiftool") is None,
    reason="exiftool not installed (Debian package 'libimage-exiftool-perl'); .ci/run installs it",
)


def fit(plane, a, b, iso=100.0):
    return PhotonTransferFit(
        plane,
        a,
        b,
        a * 0.01,
        abs(b) * 0.05,
        0.0,
        8,
        10,
        (0.01, 0.5),
        0.8,
        True,
        1.0,
        0.02,
        0.5,
        iso,
    )


@pytest.fixture(scope="module")
def series():
    cam = RawCamera(gain=(0.45, 0.5, 0.5, 0.55), read_noise=(3.0, 2.8, 2.8, 3.2))
    levels = tuple(float(v) for v in np.geomspace(0.005, 1.2, 8))
    stacks, cams = photon_transfer_series(
        cam, levels=levels, n_frames=3, plane_shape=(16, 16), rng=11
    )
    return measure_series(stacks), cams


def test_one_darktable_entry_for_all_isos(series, tmp_path):
    res, cams = series
    prof = camera_profile(res.colours, maker="Simulated", model="PTC camera")
    doc = prof.darktable_document()
    (maker,) = doc["noiseprofiles"]
    (model,) = maker["models"]
    assert [p["iso"] for p in model["profiles"]] == [100, 400, 1600]
    for p in model["profiles"]:
        a, _b = cams[float(p["iso"])].line()
        assert p["name"] == f"PTC camera iso {p['iso']}"
        np.testing.assert_allclose(p["a"], [a[0], a[1], a[3]], rtol=0.15)
    assert set(prof.dng) == {100.0, 400.0, 1600.0}
    assert all(len(d.tag_values()) == 6 for d in prof.dng.values())
    written = write_camera_profile(prof, tmp_path)
    assert json.loads(written[0].read_text()) == doc
    dng_doc = json.loads(written[1].read_text())
    (entry,) = [e for e in dng_doc["profiles"] if e["iso"] == 400]
    assert entry["values"] == list(prof.dng[400.0].tag_values())


def test_dng_offset_clamped_darktable_keeps_sign():
    fits = {
        200.0: {"R": fit("R", 1e-4, -1e-7), "G": fit("G", 1e-4, 2e-7), "B": fit("B", 1e-4, 0.0)}
    }
    prof = camera_profile(fits, maker="M", model="X")
    assert prof.darktable[0].entry()["b"] == [-1e-7, 2e-7, 0.0]
    assert prof.dng[200.0].tag_values()[1] == 0.0
    assert prof.dng[200.0].planes[0].offset_clamped
    mono = camera_profile({100.0: {"Y": fit("Y", 2e-5, 1e-7)}}, maker="Basler", model="CCD")
    assert mono.darktable[0].entry()["a"] == [2e-5] * 3
    assert len(mono.dng[100.0].tag_values()) == 2
    with pytest.raises(InvalidInputError, match="maker and model"):
        camera_profile(fits, maker="", model="X").darktable_document()


@needs_darktable
def test_darktable_accepts_the_series_profile(series, tmp_path):
    res, _ = series
    prof = camera_profile(res.colours, maker="Simulated", model="PTC camera")
    path = write_camera_profile(prof, tmp_path)[0]
    verdict = darktable_verify(path)
    assert verdict.ok, verdict.log
    assert verdict.n_profiles == 3


@needs_darktable
def test_darktable_rejects_a_broken_file(tmp_path):
    bad = tmp_path / "bad.json"
    bad.write_text(
        json.dumps(
            {
                "version": 0,
                "noiseprofiles": [
                    {
                        "maker": "M",
                        "models": [
                            {
                                "model": "X",
                                "profiles": [
                                    {
                                        "name": "X iso 100",
                                        "iso": 100,
                                        "a": [1e-5, 1e-5],
                                        "b": [1e-7] * 3,
                                    }
                                ],
                            }
                        ],
                    }
                ],
            }
        )
    )
    verdict = darktable_verify(bad)
    assert not verdict.ok
    assert verdict.errors


@needs_exiftool
@pytest.mark.shared_data
def test_dng_tag_written_into_a_copy_and_read_back(series, tmp_path, shared_data):
    src = shared_data / "raw" / "Blackmagic.dng"
    before = hashlib.sha256(src.read_bytes()).hexdigest()
    res, _ = series
    prof = camera_profile(res.colours, maker="Simulated", model="PTC camera")
    written = write_camera_profile(prof, tmp_path, dng_template=src)
    dngs = [p for p in written if p.suffix == ".dng"]
    assert [p.name for p in dngs] == [f"Blackmagic.iso{i}.dng" for i in (100, 400, 1600)]
    for p, iso in zip(dngs, (100.0, 400.0, 1600.0), strict=True):
        got = read_dng_noise_profile(p)
        want = prof.dng[iso].tag_values()
        assert len(got) == len(want)
        for g, w in zip(got, want, strict=True):
            assert float(f"{g:.6g}") == float(f"{w:.6g}")  # equal to 6 significant digits
    assert hashlib.sha256(src.read_bytes()).hexdigest() == before  # the original untouched
    with pytest.raises(InvalidInputError):
        write_dng_noise_profile(src, src, prof.dng[100.0].tag_values())
    with pytest.raises(InvalidInputError, match="S > 0 and O >= 0"):
        write_dng_noise_profile(src, tmp_path / "x.dng", [1e-5, -1.0])
    assert hashlib.sha256(src.read_bytes()).hexdigest() == before
