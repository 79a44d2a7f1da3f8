"""The stack truth is a property of the scene, not of how it is cut into strips."""

from __future__ import annotations

import numpy as np
import pytest

from camnoise.model import stack_truth as st


def _scene() -> np.ndarray:
    # a ramp up to white (clipped samples near 1) with texture, taller than two strips
    rng = np.random.default_rng(3)
    ramp = np.linspace(0.05, 1.0, 160)[None, :, None]
    img = np.clip(ramp + 0.02 * rng.standard_normal((600, 160, 3)), 0.0, 1.0)
    return np.round(img * 255) / 255


def test_strips_give_the_whole_image_truth(monkeypatch: pytest.MonkeyPatch) -> None:
    img = _scene()
    kw = dict(crf=59, sigma_s=0.10, sigma_c=0.04, n_frames=8)
    strips = st.stack_truth(img, **kw)
    monkeypatch.setattr(st, "_STRIP", 10**6)
    whole = st.stack_truth(img, **kw)
    assert np.array_equal(strips.valid, whole.valid)
    assert strips.valid[:, -8:].any()  # the bright end, where samples clip, is measured
    v = whole.valid
    # near black/white the moments are computed per group of alike pixels, whose
    # representative level depends on the strip's pixels: agreement to that resolution
    np.testing.assert_allclose(strips.sigma[v], whole.sigma[v], rtol=2e-3)
