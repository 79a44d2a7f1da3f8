import os
import stat

import numpy as np
import pytest

from camnoise._atomic import atomic_write_text
from camnoise._validate import as_rng, check_image, check_sigma
from camnoise.errors import InvalidInputError


@pytest.mark.parametrize(
    ("dtype", "scale"), [(np.uint8, 255), (np.uint16, 65535), (np.float32, 1.0), (np.float64, 1.0)]
)
@pytest.mark.parametrize("shape", [(8, 9), (8, 9, 1), (8, 9, 3)])
def test_check_image_normalises_dtype_and_shape(dtype, scale, shape):
    rng = np.random.default_rng(3)
    raw = (rng.random(shape) * scale).astype(dtype)
    before = raw.copy()
    out = check_image(raw)
    assert out.dtype == np.float64
    assert out.ndim == 3
    assert out.shape[:2] == (8, 9)
    np.testing.assert_allclose(out.reshape(raw.shape), raw.astype(np.float64) / scale)
    np.testing.assert_array_equal(raw, before)  # input untouched
    assert not np.shares_memory(out, raw)


@pytest.mark.parametrize(
    ("bad", "match"),
    [
        (np.zeros((4, 4, 2)), "shape"),
        (np.zeros(5), "shape"),
        (np.full((4, 4), np.nan), "NaN"),
        (np.full((4, 4), 2.0), "expected \\[0, 1\\]"),
        (np.zeros((4, 4), np.int16), "signed"),
        (None, "None"),
    ],
)
def test_check_image_rejects(bad, match):
    with pytest.raises(InvalidInputError, match=match):
        check_image(bad)


def test_check_image_size_and_constant():
    with pytest.raises(InvalidInputError, match="too small"):
        check_image(np.zeros((3, 30)), min_size=4)
    with pytest.raises(InvalidInputError, match="constant"):
        check_image(np.full((10, 10), 0.3), reject_constant=True)


def test_as_rng_and_sigma():
    assert as_rng(3).random() == np.random.default_rng(3).random()
    with pytest.raises(InvalidInputError, match="rng"):
        as_rng("seed")
    with pytest.raises(InvalidInputError, match=">= 0"):
        check_sigma(-0.1, "sigma_s")
    with pytest.raises(InvalidInputError, match="number"):
        check_sigma("x", "sigma_s")


def test_atomic_write_replaces_and_protects(tmp_path):
    p = tmp_path / "a.txt"
    atomic_write_text(p, "one")
    atomic_write_text(p, "two")
    assert p.read_text() == "two"
    assert [q.name for q in tmp_path.iterdir()] == ["a.txt"]  # no temp files left
    with pytest.raises(InvalidInputError, match="overwrite the input"):
        atomic_write_text(p, "three", protect=(p,))
    assert p.read_text() == "two"


def test_atomic_write_refuses_an_input_behind_dotdot(tmp_path):
    src = tmp_path / "in.txt"
    src.write_text("precious")
    for trick in (tmp_path / "nosuch" / ".." / "in.txt",
                  tmp_path / "a" / "b" / ".." / ".." / "in.txt"):
        with pytest.raises(InvalidInputError, match="overwrite the input"):
            atomic_write_text(trick, "gone", protect=(src,))
    assert src.read_text() == "precious"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["in.txt"]


def test_atomic_write_honours_the_umask(tmp_path):
    old = os.umask(0o022)
    try:
        p = atomic_write_text(tmp_path / "new.json", "{}")
        assert stat.S_IMODE(p.stat().st_mode) == 0o644
        os.umask(0o077)
        q = atomic_write_text(tmp_path / "private.json", "{}")
        assert stat.S_IMODE(q.stat().st_mode) == 0o600
        os.chmod(p, 0o640)  # a replaced file keeps its mode
        atomic_write_text(p, "[]")
        assert stat.S_IMODE(p.stat().st_mode) == 0o640
    finally:
        os.umask(old)
