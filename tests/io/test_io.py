"""Tests of camnoise.io.readers: PNG/TIFF/JPEG, OpenEXR and raw readers."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from camnoise.errors import InvalidInputError, ReadError
from camnoise.io.readers import Frame, read_image, read_raw, read_stack

cv2 = pytest.importorskip("cv2")


@pytest.fixture
def rgb16(tmp_path):
    rng = np.random.default_rng(1)
    img = rng.integers(0, 65536, (12, 17, 3), dtype=np.uint16)
    p = tmp_path / "rgb16.png"
    cv2.imwrite(str(p), img[:, :, ::-1])  # OpenCV writes BGR
    return p, img


@pytest.mark.parametrize("as_str", [True, False])
def test_png16_rgb_order_and_normalization(rgb16, as_str):
    p, img = rgb16
    f = read_image(str(p) if as_str else p)
    np.testing.assert_array_equal(f.data, img)
    np.testing.assert_allclose(f.array, img / 65535.0)
    assert f.channels == ("R", "G", "B")
    assert f.meta["bit_depth"] == 16
    assert f.array.dtype == np.float64
    assert not f.array.flags.writeable


def test_png8_gray_and_jpeg(tmp_path):
    img = np.arange(0, 240, dtype=np.uint8).reshape(12, 20)
    p = tmp_path / "g.png"
    cv2.imwrite(str(p), img)
    f = read_image(p)
    assert f.shape == (12, 20)
    np.testing.assert_allclose(f.array, img / 255.0)
    j = tmp_path / "c.jpg"
    cv2.imwrite(str(j), np.full((16, 16, 3), 128, np.uint8))
    fj = read_image(j)
    assert fj.shape == (16, 16, 3)
    assert abs(float(fj.array.mean()) - 128 / 255) < 0.01


def test_declared_bit_depth(tmp_path):
    img = np.array([[0, 2048, 4095]], dtype=np.uint16)
    p = tmp_path / "d12.png"
    cv2.imwrite(str(p), img)
    f = read_image(p, bit_depth=12)
    np.testing.assert_allclose(f.array, img / 4095.0)
    assert f.meta["clip_high"] == 4095
    big = tmp_path / "d16.png"
    cv2.imwrite(str(big), np.array([[5000]], dtype=np.uint16))
    with pytest.raises(ReadError, match="above the declared 12-bit"):
        read_image(big, bit_depth=12)
    with pytest.raises(InvalidInputError, match="bit_depth"):
        read_image(p, bit_depth=20)


def test_float_tiff_kept_as_is(tmp_path):
    img = np.linspace(-0.5, 2.0, 30, dtype=np.float32).reshape(5, 6)
    p = tmp_path / "f.tiff"
    cv2.imwrite(str(p), img)
    f = read_image(p)
    np.testing.assert_allclose(f.array, img)


def test_missing_corrupt_and_directory(tmp_path):
    with pytest.raises(ReadError, match="no such file"):
        read_image(tmp_path / "nope.png")
    bad = tmp_path / "bad.png"
    bad.write_bytes(b"\x89PNG\r\n\x1a\n garbage")
    with pytest.raises(ReadError, match=r"bad\.png"):
        read_image(bad)
    with pytest.raises(ReadError, match="directory"):
        read_image(tmp_path)
    rawbad = tmp_path / "bad.nef"
    rawbad.write_bytes(b"not a raw")
    with pytest.raises(ReadError, match=r"bad\.nef"):
        read_raw(rawbad)
    exrbad = tmp_path / "bad.exr"
    exrbad.write_bytes(b"not an exr")
    with pytest.raises(ReadError, match=r"bad\.exr"):
        read_image(exrbad)
    with pytest.raises(InvalidInputError, match="nonfinite"):
        read_image(bad, nonfinite="ignore")


def test_read_stack_is_lazy(tmp_path, rgb16):
    p, img = rgb16
    it = read_stack([p, tmp_path / "missing.png"])
    first = next(it)
    assert first.meta["index"] == 0
    np.testing.assert_array_equal(first.data, img)
    with pytest.raises(ReadError, match=r"missing\.png"):
        next(it)


def test_frame_is_read_only_and_normalizes_per_channel():
    data = np.array([[[100, 200], [300, 400]]], dtype=np.uint16)
    f = Frame(data, np.array([100.0, 0.0]), np.array([0.01, 0.001]), {})
    np.testing.assert_allclose(f.array, [[[0.0, 0.2], [2.0, 0.4]]])
    with pytest.raises(ValueError, match="read-only"):
        f.data[0, 0, 0] = 1
    data[0, 0, 0] = 7  # the caller's array stays writeable
    with pytest.raises(InvalidInputError, match="per channel"):
        Frame(data, np.zeros(3), 1.0, {})


# --------------------------------------------------------------------------- shared data
def exr(shared_data: Path, name: str) -> Path:
    p = shared_data / "exr" / "openexr-images" / name
    if not p.exists():
        pytest.skip(f"{p} not in the shared data")
    return p


@pytest.mark.shared_data
def test_exr_layouts(shared_data):
    f = read_image(exr(shared_data, "ScanLines/Desk.exr"))
    assert f.shape == (874, 644, 3)  # RGBA: alpha dropped
    assert f.channels == ("R", "G", "B")
    assert f.meta["bit_depth"] == 16
    g = read_image(exr(shared_data, "LuminanceChroma/Garden.exr"))
    assert g.shape == (493, 874)
    assert g.meta["tiled"]
    yc = read_image(exr(shared_data, "Chromaticities/Rec709_YC.exr"))
    assert yc.channels == ("Y",)
    assert yc.meta["chroma_dropped"]
    mip = read_image(exr(shared_data, "MultiResolution/ColorCodedLevels.exr"))
    assert mip.shape == (512, 512, 3)  # level 0
    wide = read_image(exr(shared_data, "TestImages/WideFloatRange.exr"))
    assert wide.channels == ("G",)
    assert wide.meta["bit_depth"] == 32
    t07 = read_image(exr(shared_data, "DisplayWindow/t07.exr"))
    assert t07.meta["data_window"] == [[0, 0], [399, 299]]
    assert t07.meta["display_window"] == [[-40, -40], [440, 330]]
    assert t07.shape == (300, 400, 3)


@pytest.mark.shared_data
def test_exr_nonfinite(shared_data):
    p = exr(shared_data, "TestImages/BrightRingsNanInf.exr")
    with pytest.raises(ReadError, match="NaN or Inf"):
        read_image(p)
    f = read_image(p, nonfinite="keep")
    assert f.meta["n_nonfinite"] == int(np.count_nonzero(~np.isfinite(f.data)))
    assert f.meta["n_nonfinite"] > 0


def raw(shared_data: Path, name: str) -> Path:
    p = shared_data / "raw" / name
    if not p.exists():
        pytest.skip(f"{p} not in the shared data")
    return p


@pytest.mark.shared_data
def test_dng_cfa_planes(shared_data):
    f = read_raw(raw(shared_data, "Blackmagic.dng"), sha256=True)
    assert f.shape == (1088, 2064, 4)
    assert f.channels == ("R", "G1", "G2", "B")
    assert f.meta["cfa_pattern"] == "RGGB"
    assert f.meta["black_level"] == [512.0] * 4
    assert f.meta["white_level"] == 65535.0
    assert f.meta["sha256"].startswith("adb7beb2")
    a = f.array
    assert a.min() >= (0 - 512) / (65535 - 512)
    assert a.max() <= 1.0
    assert f.data.dtype == np.uint16
    # linearized by LibRaw: many more levels than 12 bits' worth of steps near white
    assert np.unique(f.data).size > 1000


@pytest.mark.shared_data
def test_dng_rgb_and_read_image_dispatch(shared_data):
    p = raw(shared_data, "Blackmagic.dng")
    f = read_image(p, raw_mode="rgb")
    assert f.data.shape[2:] == (3,)
    assert f.data.dtype == np.uint16
    assert f.meta["developed"]
    assert read_image(p).shape == (1088, 2064, 4)


@pytest.mark.shared_data
def test_film_scanner_nef_is_not_bayer(shared_data):
    p = raw(shared_data, "Nikon_uncompressed.nef")
    with pytest.raises(ReadError, match="not a 2x2 Bayer mosaic"):
        read_raw(p)
    f = read_raw(p, mode="rgb")
    assert f.shape == (593, 869, 3)


@pytest.mark.shared_data
def test_emva_png_is_12_bit(shared_data):
    p = (
        shared_data
        / "stacks"
        / "EMVA1288_ReferenceSet_001_CCD_12Bit"
        / "images"
        / "b_010_snap_001.png"
    )
    if not p.exists():
        pytest.skip("EMVA set not in the shared data")
    f = read_image(p, bit_depth=12)
    assert f.shape == (480, 640)
    assert f.array.mean() * 4095 == pytest.approx(1125, abs=2)


def test_jpeg_exif_iso_and_exposure(tmp_path):
    Image = pytest.importorskip("PIL.Image")
    im = Image.fromarray(np.full((8, 8, 3), 100, np.uint8))
    exif = Image.Exif()
    exif.get_ifd(0x8769)[0x829A] = 0.005  # ExposureTime
    exif.get_ifd(0x8769)[0x8827] = 400  # ISO
    p = tmp_path / "e.jpg"
    im.save(p, exif=exif)
    f = read_image(p)
    assert f.meta["iso"] == 400
    assert f.meta["exposure"] == pytest.approx(0.005)


def _png16_with_sbit(path, img, sbit):
    """A 16-bit greyscale PNG with an sBIT chunk (OpenCV cannot write one)."""
    import struct
    import zlib

    def chunk(t, d):
        return struct.pack(">I", len(d)) + t + d + struct.pack(">I", zlib.crc32(t + d))

    rows = b"".join(b"\x00" + r.astype(">u2").tobytes() for r in img)
    ihdr = struct.pack(">IIBBBBB", img.shape[1], img.shape[0], 16, 0, 0, 0, 0)
    path.write_bytes(b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", ihdr) + chunk(b"sBIT", bytes([sbit]))
                     + chunk(b"IDAT", zlib.compress(rows)) + chunk(b"IEND", b""))
    return path


def test_12_bit_data_in_a_16_bit_png_is_detected(tmp_path):
    import warnings

    import cv2

    from camnoise.errors import CamnoiseWarning

    img = np.array([[0, 1000, 4095], [17, 2048, 3000]], dtype=np.uint16)
    p = _png16_with_sbit(tmp_path / "sbit.png", img, 12)
    with pytest.warns(CamnoiseWarning, match="read as 12-bit") as rec:
        f = read_image(p)
    assert rec[0].filename == __file__  # the warning points at the caller
    assert f.meta["bit_depth"] == 12
    assert f.array.max() == 1.0
    plain = tmp_path / "plain.png"
    cv2.imwrite(str(plain), img)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        f = read_image(plain)  # no sBIT: a dark 16-bit image looks alike, so no guess
        assert f.meta["bit_depth"] == 16
        assert f.meta["occupied_bits"] == 12
        assert read_image(plain, bit_depth=12).array.max() == 1.0
        full = tmp_path / "full.png"
        cv2.imwrite(str(full), np.array([[0, 40000]], dtype=np.uint16))
        assert read_image(full).meta["occupied_bits"] == 16


def test_scene_linear_to_unit():
    from camnoise.io.scaling import scene_linear_to_unit

    data = np.linspace(0, 8, 1001, dtype=np.float32).reshape(1, -1)
    f = Frame(data, 0.0, 1.0, {"path": "x.exr"})
    a, notes = scene_linear_to_unit(f)
    assert a.max() == 1.0
    assert "white point" in notes[0]
    np.testing.assert_allclose(a[0, :900], data[0, :900] / np.percentile(data, 99.9))
    a, notes = scene_linear_to_unit(f, exposure=-3)
    np.testing.assert_allclose(a, data / 8)
    assert not any("white point" in n for n in notes)
    a, _ = scene_linear_to_unit(f, scale=0.25)
    np.testing.assert_allclose(a, np.clip(data / 4, 0, 1))
    bad = data.copy()
    bad[0, :3] = [np.nan, np.inf, -np.inf]
    fb = Frame(bad, 0.0, 1.0, {"path": "nan.exr"})
    with pytest.raises(ReadError, match="nonfinite='clip'"):
        scene_linear_to_unit(fb)
    with pytest.raises(ReadError, match="--nonfinite clip"):
        scene_linear_to_unit(fb, cli=True)
    a, notes = scene_linear_to_unit(fb, nonfinite="clip", scale=1 / 8)
    assert a[0, :3].tolist() == [0.0, 1.0, 0.0]
    assert np.isfinite(a).all()
    with pytest.raises(InvalidInputError, match="scale"):
        scene_linear_to_unit(f, scale=-1)
