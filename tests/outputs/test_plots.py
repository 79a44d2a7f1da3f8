"""What the plots show: legends, axis limits, truth versus estimate, EMVA panels."""

import numpy as np
import pytest

from camnoise.nlf import N_BINS, NLF, NoiseSamples, bin_centers
from camnoise.outputs import plots


@pytest.fixture
def figures(monkeypatch):
    """Keep the matplotlib figures the plot functions build (instead of closing them)."""
    kept = []

    def keep(fig, path, protect):
        kept.append(fig)
        return b""

    monkeypatch.setattr(plots, "_fig_bytes", keep)
    yield kept
    plt = plots._pyplot()
    for f in kept:
        plt.close(f)


def _legend(ax):
    leg = ax.get_legend()
    return [t.get_text() for t in leg.get_texts()] if leg is not None else []


def _nlf(valid=slice(30, 220), samples=None):
    x = bin_centers()
    v = np.zeros((1, N_BINS), bool)
    v[0, valid] = True
    return NLF(x, (0.01 + 0.02 * x)[None], v, channels=("Y",), method="liu2006",
               samples=samples)


def test_extrapolated_dashes_are_in_the_legend(figures):
    plots.plot_nlf(_nlf())
    labels = _legend(figures[0].axes[0])
    assert "extrapolated (no data support)" in labels
    plots.plot_nlf(_nlf(valid=slice(0, N_BINS)))
    assert "extrapolated (no data support)" not in _legend(figures[1].axes[0])


def test_a_truth_plot_is_drawn_as_truth(figures):
    plots.plot_nlf(_nlf(), is_truth=True)
    ax = figures[0].axes[0]
    labels = _legend(ax)
    assert labels == ["true NLF"]
    assert not any("estimate" in t for t in labels)
    assert not ax.patches  # no shaded "valid range"


def test_the_envelope_stays_on_the_axis(figures, rng):
    n = 2000
    intensity = rng.uniform(0.05, 0.95, n)
    sigma = 0.01 + 0.02 * intensity + rng.exponential(0.002, n)
    # A few bins hold only textured segments: their minimum is far above the rest.
    sigma[:40] = 0.5
    intensity[:40] = 0.97  # a bin no smooth segment reached
    s = NoiseSamples(intensity, sigma, np.full(n, 64), np.zeros(n, int), np.full(n, 64.0),
                     channels=("Y",))
    plots.plot_samples(_nlf(samples=s))
    ax = figures[0].axes[0]
    top = ax.get_ylim()[1]
    env = next(line for line in ax.get_lines() if line.get_label() == "lower envelope")
    y = np.asarray(env.get_ydata(), dtype=float)
    assert np.nanmax(y) <= top + 1e-12
    assert top < 0.2  # the axis still shows the samples, not the outlying bin
    assert "envelope above the axis" in _legend(ax)


def test_emva_plot_has_photon_transfer_and_snr_panels(figures):
    from types import SimpleNamespace

    K, sd, eta = 0.3, 10.0, 0.5
    photons = np.geomspace(10, 30000, 20)
    mu_e = eta * photons
    mean = K * mu_e + 40
    var = K**2 * (sd**2 + mu_e)
    emva = SimpleNamespace(K=K, K_stderr=0.001, mean=mean, var=var,
                           dark_mean=np.full(20, 40.0), dark_var=np.full(20, (K * sd) ** 2),
                           fit_range=(0, 15), u_y_sat=float(mean[17] - 40),
                           photons=photons, quantum_efficiency=eta, sigma_d=sd,
                           u_p_sat=float(photons[17]))
    plots.plot_emva(emva)
    ax1, ax2 = figures[0].axes
    assert ax1.get_title() == "photon transfer"
    assert ax2.get_title() == "signal-to-noise ratio"
    assert ax2.get_xscale() == "log"
    fit = next(line for line in ax1.get_lines() if line.get_label().startswith("K = 0.3"))
    x, y = fit.get_data()
    assert y[-1] / x[-1] == pytest.approx(K)
    snr = next(line for line in ax2.get_lines() if line.get_label() == "measured SNR")
    np.testing.assert_allclose(snr.get_ydata(), (mean - 40) / np.sqrt(var))
