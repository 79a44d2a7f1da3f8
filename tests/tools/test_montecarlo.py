"""tools/lab/montecarlo.py: the Monte Carlo NLF of a known camera, and its argument checks."""

import numpy as np
import pytest
from lab.montecarlo import measure_demosaic_mc, measure_nlf_mc

from camnoise.errors import InvalidInputError


def test_staircase_of_white_noise_measures_its_sigma():
    mc = measure_nlf_mc("linear", 0.0, 0.02, rng=0, n_rows=64, demosaic=False)
    assert mc.method == "mc"
    assert abs(np.median(mc.sigma[0][mc.valid[0]]) - 0.02) < 0.001


def test_bad_arguments():
    with pytest.raises(InvalidInputError, match="n_side"):
        measure_demosaic_mc(59, 0.1, 0.01, [0.5], n_side=30)
    with pytest.raises(InvalidInputError, match="n_rows"):
        measure_nlf_mc(59, 0.1, 0.01, n_rows=3)
    with pytest.raises(InvalidInputError, match="abscissa"):
        measure_nlf_mc(59, 0.1, 0.01, abscissa="noisy")
