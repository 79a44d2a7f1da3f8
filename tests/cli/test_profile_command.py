"""``camnoise profile SESSION``: a series session on disk, grouped by the files' EXIF."""

from __future__ import annotations

import io
import json
import shutil

import numpy as np
import pytest
from lab.synthetic import RawCamera, photon_transfer_series

from camnoise.cli import main


def write_series_session(folder, *, rng=3):
    """Monochrome 16-bit TIFFs with ISO and exposure time in their EXIF, one file per frame."""
    from PIL import Image

    cam = RawCamera(gain=(0.5,) * 4, read_noise=(3.0,) * 4, black=0, white=65535)
    levels = tuple(float(v) for v in np.geomspace(0.005, 0.9, 8))
    stacks, cams = photon_transfer_series(
        cam, isos=(100.0, 800.0), levels=levels, n_frames=3, plane_shape=(16, 16), rng=rng
    )
    (folder / "raw").mkdir(parents=True)
    k = 0
    for s in stacks:
        for f in s.frames:
            mosaic = f.data[:, :, 0]  # one CFA site as a monochrome frame
            exif = Image.Exif()
            exif[0x8827] = int(s.iso)  # ISOSpeedRatings
            exif[0x829A] = float(s.exposure)  # ExposureTime
            Image.fromarray(np.ascontiguousarray(mosaic)).save(
                folder / "raw" / f"f{k:04d}.tif", exif=exif
            )
            k += 1
    (folder / "session.toml").write_text(
        '[session]\nname = "sim_ptc"\nmaker = "Simulated"\nmodel = "PTC mono"\n'
        'kind = "processed"\n\n[series]\ngroup_by = "exif"\nframes = ["raw/*.tif"]\n'
    )
    return cams


def run(*argv):
    out, err = io.StringIO(), io.StringIO()
    code = main(list(argv), stdout=out, stderr=err)
    return code, out.getvalue(), err.getvalue()


def test_profile_command_writes_profiles_and_report(tmp_path):
    cams = write_series_session(tmp_path / "sess")
    out = tmp_path / "out"
    check = ["--check"] if shutil.which("darktable-cli") else []
    code, stdout, err = run("profile", str(tmp_path / "sess"), "--out", str(out), "--json", *check)
    assert code == 0, err
    doc = json.loads(stdout)
    assert doc["series"]["isos"] == [100.0, 800.0]
    assert len(doc["series"]["stacks"]) == 16  # 8 exposures x 2 ISOs found from EXIF
    dt = json.loads((out / "noiseprofiles.json").read_text())
    (model,) = dt["noiseprofiles"][0]["models"]
    assert [p["iso"] for p in model["profiles"]] == [100, 800]
    for p in model["profiles"]:
        a, _b = cams[float(p["iso"])].line()
        fs = 65535.0 / cams[float(p["iso"])].full_scale  # TIFF levels are of 65535
        assert p["a"][0] == pytest.approx(a[0] / fs, rel=0.15)
    assert (out / "photon_transfer.png").stat().st_size > 10_000
    assert (out / "dng_noiseprofile.json").is_file()
    if check:
        assert doc["darktable"]["ok"]
        assert doc["darktable"]["n_profiles"] == 2


def test_profile_command_needs_a_series(tmp_path):
    (tmp_path / "s").mkdir()
    (tmp_path / "s" / "session.toml").write_text('[session]\nname = "x"\n')
    code, _out, err = run("profile", str(tmp_path / "s"), "--no-write")
    assert code == 1
    assert "no [series] table" in err


def test_profile_refuses_a_dng_of_another_camera_unless_forced(tmp_path, shared_data):
    # Issue item: a Blackmagic DNG was tagged with a profile of another camera, silently.
    write_series_session(tmp_path / "sess")
    dng = shared_data / "raw" / "Blackmagic.dng"
    if shutil.which("exiftool") is None:
        pytest.skip("exiftool is not installed")
    code, _out, err = run("profile", str(tmp_path / "sess"), "--out", str(tmp_path / "o"),
                          "--dng", str(dng), "-q")
    assert code == 1
    assert "Blackmagic" in err
    assert "PTC mono" in err
    assert "--force" in err
    assert not (tmp_path / "o").exists() or not list((tmp_path / "o").iterdir())
    code, _out, err = run("profile", str(tmp_path / "sess"), "--out", str(tmp_path / "o"),
                          "--dng", str(dng), "--force", "-q")
    assert code == 0, err
    assert list((tmp_path / "o").glob("Blackmagic.iso*.dng"))
