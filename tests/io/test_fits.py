"""FITS frames: BITPIX 8/16/32/−32, BZERO/BSCALE, first image HDU, BAYERPAT."""

from __future__ import annotations

import numpy as np
import pytest

from camnoise.errors import ReadError
from camnoise.io.readers import read_image

fits = pytest.importorskip("astropy.io.fits", reason="astropy (optional extra 'fits') missing")


def write(path, data, **header):
    hdu = fits.PrimaryHDU(data)
    for k, v in header.items():
        hdu.header[k] = v
    hdu.writeto(path)
    return path


def test_bitpix_8_16_32_keep_exact_unsigned_values(tmp_path):
    rng = np.random.default_rng(1)
    a8 = rng.integers(0, 256, (6, 8), dtype=np.uint8)
    f8 = read_image(write(tmp_path / "a8.fits", a8))
    assert f8.data.dtype == np.uint8
    np.testing.assert_array_equal(f8.data, a8)
    assert f8.meta["bitpix"] == 8
    # astropy writes uint16 as BITPIX 16 with BZERO 32768 (the FITS unsigned convention)
    a16 = rng.integers(0, 65536, (6, 8)).astype(np.uint16)
    f16 = read_image(write(tmp_path / "a16.fits", a16))
    assert f16.data.dtype == np.uint16
    np.testing.assert_array_equal(f16.data, a16)
    assert f16.meta["bitpix"] == 16
    assert f16.array.max() == pytest.approx(a16.max() / 65535)
    # 12-bit data declared
    a12 = (a16 >> 4).astype(np.uint16)
    f12 = read_image(write(tmp_path / "a12.fit", a12), bit_depth=12)
    assert f12.array.max() == pytest.approx(a12.max() / 4095)
    with pytest.raises(ReadError, match="above bit depth 12"):
        read_image(tmp_path / "a16.fits", bit_depth=12)
    a32 = rng.integers(0, 2**20, (6, 8)).astype(np.uint32)
    f32 = read_image(write(tmp_path / "a32.fits", a32))
    assert f32.meta["bitpix"] == 32
    np.testing.assert_array_equal(f32.data, a32)


def test_bscale_bzero_and_float_data(tmp_path):
    stored = np.arange(12, dtype=np.int16).reshape(3, 4)
    p = tmp_path / "scaled.fits"
    hdu = fits.PrimaryHDU(stored)
    hdu.header["BSCALE"] = 2.5
    hdu.header["BZERO"] = 100.0
    hdu.header["SATURATE"] = 1000.0
    hdu.writeto(p, output_verify="ignore")
    f = read_image(p)
    np.testing.assert_allclose(f.data, 100.0 + 2.5 * stored)  # physical values
    np.testing.assert_allclose(f.array, (100.0 + 2.5 * stored) / 1000.0)
    fl = np.linspace(0, 1, 12, dtype=np.float32).reshape(3, 4)
    g = read_image(write(tmp_path / "f32.fits", fl))
    assert g.meta["bitpix"] == -32
    np.testing.assert_allclose(g.array, fl)
    big = write(tmp_path / "adu.fits", fl * 4000)
    with pytest.raises(ReadError, match="pass bit_depth"):
        read_image(big)
    np.testing.assert_allclose(read_image(big, bit_depth=12).array, fl * 4000 / 4095, rtol=1e-6)
    nan = fl.copy()
    nan[0, 0] = np.nan
    with pytest.raises(ReadError, match="NaN"):
        read_image(write(tmp_path / "nan.fits", nan))


def test_first_image_hdu_and_header_metadata(tmp_path):
    p = tmp_path / "ext.fits"
    img = np.full((4, 6), 7, np.uint8)
    hdr = fits.Header()
    hdr["EXPTIME"] = 0.25
    hdr["ISOSPEED"] = 800
    fits.HDUList([fits.PrimaryHDU(), fits.ImageHDU(img, header=hdr)]).writeto(p)
    f = read_image(p)
    np.testing.assert_array_equal(f.data, img)
    assert f.meta["exposure"] == 0.25
    assert f.meta["iso"] == 800.0
    empty = tmp_path / "empty.fits"
    fits.PrimaryHDU().writeto(empty)
    with pytest.raises(ReadError, match="no image data"):
        read_image(empty)


@pytest.mark.parametrize("pattern", ["RGGB", "GRBG", "BGGR"])
def test_bayer_pattern_gives_cfa_planes(tmp_path, pattern):
    mosaic = np.zeros((8, 10), np.uint16)
    value = {"R": 100, "G": 200, "B": 300}
    for k, letter in enumerate(pattern):
        mosaic[k // 2 :: 2, k % 2 :: 2] = value[letter]
    f = read_image(write(tmp_path / "bayer.fits", mosaic, BAYERPAT=pattern))
    assert f.data.shape == (4, 5, 4)
    assert [c[0] for c in f.channels] == list(pattern)
    assert "G1" in f.channels
    assert "G2" in f.channels
    for k, letter in enumerate(pattern):
        assert np.all(f.data[:, :, k] == value[letter])
    mono = read_image(tmp_path / "bayer.fits", raw_mode="rgb")
    assert mono.data.shape == (8, 10)


def test_fits_frames_make_a_stack(tmp_path):
    from camnoise.stacks.stack import StackOptions, measure_stack_nlf

    rng = np.random.default_rng(2)
    paths = []
    for k in range(4):
        frame = np.clip(np.rint(20000 + rng.normal(0, 50, (32, 64))), 0, 65535).astype(np.uint16)
        paths.append(write(tmp_path / f"f{k}.fits", frame, BAYERPAT="RGGB"))
    res = measure_stack_nlf(paths, StackOptions(min_pixels_per_bin=10))
    assert res.channels == ("R", "G1", "G2", "B")
    sig = res.sigma[res.valid]
    assert np.median(sig) * 65535 == pytest.approx(50, rel=0.1)
