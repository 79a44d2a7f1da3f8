"""tools/eval_real_pairs.py without its optional peer."""

import sys

import numpy as np
import pytest

from camnoise.nlf import NLF, bin_centers
from camnoise.outputs import report


@pytest.fixture
def tool(load_tool):
    return load_tool("eval_real_pairs")


def test_missing_pywavelets_skips_the_peer_with_a_message(tool, tmp_path, monkeypatch,
                                                         capsys, rng):
    import camnoise

    root = tmp_path / "real_pairs" / "nam_cbdnet"
    (root / "Nam_patches").mkdir(parents=True)
    (root / "Nam_patch_GT").mkdir()
    clean = np.tile(np.linspace(0.1, 0.9, 128), (128, 1))[..., None].repeat(3, axis=2)
    noisy = np.clip(clean + 0.02 * rng.standard_normal(clean.shape), 0, 1)
    (root / "Nam_patches" / "1_noise.png").write_bytes(report.encode_png(noisy))
    (root / "Nam_patch_GT" / "1_gt.png").write_bytes(report.encode_png(clean))

    def fake(image, **_kw):
        x = bin_centers()
        s = np.full((3, 256), 0.02)
        return NLF(x, s, np.ones(s.shape, bool), channels=("R", "G", "B"))

    monkeypatch.setattr(camnoise, "estimate_nlf", fake)
    monkeypatch.setitem(sys.modules, "pywt", None)  # import pywt now raises ImportError
    assert tool.main(["--data", str(tmp_path)]) == 0
    out, err = capsys.readouterr()
    assert "skipping the skimage estimate_sigma peer: PyWavelets is not installed" in err
    assert "median relative error: camnoise" in out
