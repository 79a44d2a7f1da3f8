"""What the plots show: legends off the data and the labels, units, truth, EMVA, names, thumbs."""

from types import SimpleNamespace

import cv2
import numpy as np
import pytest

from camnoise.nlf import N_BINS, NLF, NoiseSamples, PosteriorNLF, StackNLF, bin_centers
from camnoise.outputs import plots, ptc_report
from camnoise.outputs.compare import compare
from camnoise.outputs.repeat import repeatability


@pytest.fixture
def figures(monkeypatch):
    """Keep the figures the plot functions render (legend added, drawn once)."""
    kept = []
    render = plots.render

    def keep(fig, *args, **kwargs):
        out = render(fig, *args, **kwargs)
        kept.append(fig)
        return out

    monkeypatch.setattr(plots, "render", keep)
    monkeypatch.setattr(ptc_report, "render", keep)
    return kept


def _labels(fig):
    return [t.get_text() for leg in fig.legends for t in leg.get_texts()]


def _nlf(valid=slice(30, 220), samples=None, channels=("R", "G", "B")):
    x = bin_centers()
    v = np.zeros((len(channels), N_BINS), bool)
    v[:, valid] = True
    sigma = np.stack([(0.01 + 0.02 * c / 3 + 0.02 * x) for c in range(len(channels))])
    return NLF(x, sigma, v, channels=channels, method="liu2006", samples=samples)


def _samples(rng, n=20_000, channels=3):
    intensity = rng.uniform(0.05, 0.95, n)
    sigma = 0.01 + 0.02 * intensity + rng.exponential(0.004, n)
    return NoiseSamples(intensity, sigma, np.full(n, 256.0), rng.integers(0, channels, n),
                        np.full(n, 200.0), channels=("R", "G", "B")[:channels] or ("Y",))


def _stack(nlf):
    s = nlf.sigma
    return StackNLF(nlf.intensity, s, 0.95 * s, 1.05 * s, np.full(s.shape, 5000.0),
                    nlf.valid.copy(), channels=nlf.channels, n_frames=8)


def _emva():
    K, sd, eta = 0.3, 10.0, 0.5
    photons = np.geomspace(10, 30000, 20)
    mu_e = eta * photons
    mean = K * np.minimum(mu_e, mu_e[15]) + 40  # saturates after step 15
    var = K**2 * (sd**2 + mu_e)
    var[16:] = var[15] / 4  # the variance collapses at saturation
    return SimpleNamespace(K=K, K_stderr=0.001, mean=mean, var=var,
                           dark_mean=np.full(20, 40.0), dark_var=np.full(20, (K * sd) ** 2),
                           fit_range=(0, 12), u_y_sat=float(mean[15] - 40), photons=photons,
                           quantum_efficiency=eta, sigma_d=sd, u_p_sat=float(photons[15]))


def _draw_every_plot(rng):
    """Call each plot with data that fills its panels (legends are crowded, on purpose)."""
    base = _nlf(samples=_samples(rng))
    post = PosteriorNLF(base.intensity, base.sigma, 0.85 * base.sigma, 1.15 * base.sigma, 0.9,
                        base, channels=base.channels)
    st = _stack(_nlf(valid=slice(5, 250)))
    plots.plot_nlf(base, full_scale=255)
    plots.plot_nlf(post, truth=_nlf(valid=slice(0, N_BINS)), full_scale=4095)
    plots.plot_nlf(_nlf(channels=("Y",)), is_truth=True)
    plots.plot_samples(base, full_scale=255)
    plots.plot_stack_vs_single(st, _nlf(), full_scale=65535)
    plots.plot_comparison(compare(post, st), truth=_nlf(), full_scale=255)
    rep = repeatability([_nlf(), _nlf(), _nlf()], labels=["a", "b", "c"], threshold=0.05)
    plots.plot_repeatability(list(rep.nlfs), ["1", "2", "3"], outliers=(1,))
    plots.plot_emva(_emva())


def _drawn_ticks(ax):
    """The tick labels matplotlib draws (those at a tick inside the view limits)."""
    out = []
    for labels, (lo, hi), k in ((ax.get_xticklabels(), ax.get_xlim(), 0),
                                (ax.get_yticklabels(), ax.get_ylim(), 1)):
        out += [t for t in labels if min(lo, hi) <= t.get_position()[k] <= max(lo, hi)]
    for child in ax.child_axes:  # the secondary (normalized) axis
        out += [*child.get_yticklabels(), child.yaxis.label]
    return out


def _boxes_overlap(a, b):
    return a.x0 < b.x1 and b.x0 < a.x1 and a.y0 < b.y1 and b.y0 < a.y1


def _data_points(ax):
    """Display coordinates of everything drawn from data on ``ax``."""
    pts = [np.zeros((0, 2))]
    for line in ax.get_lines():
        xy = np.asarray(line.get_xydata(), dtype=float)
        pts.append(ax.transData.transform(xy[np.all(np.isfinite(xy), axis=1)]))
    for coll in ax.collections:
        xy = np.asarray(coll.get_offsets(), dtype=float)
        if xy.size and coll.get_offset_transform() is ax.transData:
            pts.append(ax.transData.transform(xy))
        for path in coll.get_paths():
            v = path.vertices[np.all(np.isfinite(path.vertices), axis=1)]
            pts.append(coll.get_transform().transform(v))
    return np.concatenate(pts)


def test_legends_overlap_no_data_point_and_no_axis_label(figures, rng):
    _draw_every_plot(rng)
    assert len(figures) == 8
    for fig in figures:
        renderer = fig.canvas.get_renderer()
        assert fig.legends, "every plot has its legend"
        for leg in fig.legends:
            box = leg.get_window_extent(renderer)
            assert fig.bbox.x0 <= box.x0  # inside the image
            assert box.x1 <= fig.bbox.x1
            assert fig.bbox.y0 <= box.y0
            assert box.y1 <= fig.bbox.y1
            for ax in fig.axes:
                xy = _data_points(ax)
                inside = ((xy[:, 0] > box.x0) & (xy[:, 0] < box.x1) & (xy[:, 1] > box.y0)
                          & (xy[:, 1] < box.y1))
                assert not inside.any(), f"{inside.sum()} data points under the legend"
                assert not _boxes_overlap(box, ax.get_window_extent(renderer))
                for t in [ax.xaxis.label, ax.yaxis.label, ax.title, *_drawn_ticks(ax)]:
                    if t.get_visible() and t.get_text():
                        assert not _boxes_overlap(box, t.get_window_extent(renderer)), t
            if fig._suptitle is not None:
                assert not _boxes_overlap(box, fig._suptitle.get_window_extent(renderer))


def test_a_legend_inside_the_axes_would_fail_the_check(rng):
    """The check above finds overlaps: a legend at "best" on crowded data covers points."""
    fig, (ax,) = plots.figure(4, 3)
    x = rng.uniform(0, 1, (2000, 2))
    ax.scatter(x[:, 0], x[:, 1], label="samples")
    leg = ax.legend(loc="best")
    fig.canvas.draw()
    box = leg.get_window_extent(fig.canvas.get_renderer())
    xy = _data_points(ax)
    assert ((xy[:, 0] > box.x0) & (xy[:, 0] < box.x1) & (xy[:, 1] > box.y0)
            & (xy[:, 1] < box.y1)).any()


def test_the_series_plot_keeps_its_legend_off_the_data(figures):
    from camnoise.stacks.ptc import PTCPoints
    from camnoise.stacks.series import SeriesResult

    x = np.geomspace(0.002, 0.99, 24)
    var = 2e-4 * np.minimum(x, 0.8) + 1e-6
    pts = PTCPoints(x, var, np.full(24, 1e4), np.geomspace(1e-3, 1, 24), np.arange(24.0))
    fit = SimpleNamespace(a=2e-4, b=1e-6, a_se=1e-6, b_se=1e-8, saturation=0.8,
                          fit_range=(0.002, 0.56), variance=lambda v: 2e-4 * v + 1e-6)
    res = SimpleNamespace(isos=(100.0,), points={100.0: {"G": pts}}, colours={100.0: {"G": fit}},
                          curves=lambda: {"G": {"iso": [100.0], "a": [2e-4], "a_se": [1e-6],
                                                "b": [1e-6], "b_se": [1e-8]}})
    assert SeriesResult  # the type the plot takes; a stand-in with its attributes here
    ptc_report.plot_series(res)
    fig = figures[0]
    ax_snr = fig.axes[1]
    snr = next(line for line in ax_snr.get_lines() if line.get_marker() == ".")
    assert np.max(snr.get_xdata()) <= 0.8  # saturated levels carry no SNR
    renderer = fig.canvas.get_renderer()
    box = fig.legends[0].get_window_extent(renderer)
    for ax in fig.axes:
        assert not _boxes_overlap(box, ax.get_window_extent(renderer))


def test_units_are_code_values_with_normalized_on_the_other_axis(figures):
    plots.plot_nlf(_nlf(), full_scale=255)
    ax = figures[0].axes[0]
    assert ax.get_xlim() == (0, 255)
    assert ax.get_ylabel() == "σ (DN)"
    sec = ax.child_axes[0]
    assert sec.get_ylabel() == "σ (normalized)"
    line = next(li for li in ax.get_lines() if li.get_label() == "R")
    np.testing.assert_allclose(np.nanmax(line.get_ydata()), 255 * np.max(_nlf().sigma[0, 30:220]))
    plots.plot_nlf(_nlf())
    assert figures[1].axes[0].get_ylabel() == "σ (normalized)"


def test_extrapolated_parts_are_dashed_over_grey_where_no_channel_has_data(figures):
    plots.plot_nlf(_nlf())
    fig = figures[0]
    ax = fig.axes[0]
    assert "extrapolated (no data support)" in _labels(fig)
    assert "no data: curve from the prior" in _labels(fig)
    dashed = [li for li in ax.get_lines() if li.get_linestyle() == "--" and len(li.get_xdata())]
    assert len(dashed) == 3
    spans = [p for p in ax.patches]
    assert len(spans) == 2  # below bin 30 and above bin 220
    plots.plot_nlf(_nlf(valid=slice(0, N_BINS)))
    assert "extrapolated (no data support)" not in _labels(figures[1])


def test_a_truth_plot_is_drawn_as_truth(figures):
    plots.plot_nlf(_nlf(channels=("Y",)), is_truth=True)
    fig = figures[0]
    assert _labels(fig) == ["true NLF Y"]
    assert not fig.axes[0].patches  # no "no data" background


def test_the_envelope_stays_on_the_axis_and_samples_are_a_subsample(figures, rng):
    n = 20_000
    intensity = rng.uniform(0.05, 0.95, n)
    sigma = 0.01 + 0.02 * intensity + rng.exponential(0.002, n)
    # A few bins hold only textured segments: their minimum is far above the rest.
    sigma[:400] = 0.5
    intensity[:400] = 0.97  # a bin no smooth segment reached
    s = NoiseSamples(intensity, sigma, np.full(n, 64), np.zeros(n, int), np.full(n, 64.0),
                     channels=("Y",))
    plots.plot_samples(_nlf(samples=s, channels=("Y",)))
    fig = figures[0]
    ax = fig.axes[0]
    top = ax.get_ylim()[1]
    env = next(line for line in ax.get_lines() if line.get_label() == "lower envelope")
    assert np.nanmax(np.asarray(env.get_ydata(), dtype=float)) <= top + 1e-12
    assert top < 0.2  # the axis still shows the samples, not the outlying bin
    assert "envelope above the axis" in _labels(fig)
    dots = ax.collections[0]
    assert len(dots.get_offsets()) == plots.MAX_POINTS
    assert dots.get_rasterized()


def test_emva_snr_stops_at_saturation(figures):
    emva = _emva()
    plots.plot_emva(emva)
    ax1, ax2 = figures[0].axes[:2]
    assert ax1.get_title() == "photon transfer"
    assert ax2.get_xscale() == "log"
    fit = next(line for line in ax1.get_lines() if line.get_label().startswith("K = 0.3"))
    x, y = fit.get_data()
    assert y[-1] / x[-1] == pytest.approx(emva.K)
    snr = next(line for line in ax2.get_lines() if line.get_label() == "measured SNR")
    mu = emva.mean - 40
    np.testing.assert_allclose(snr.get_ydata(), (mu / np.sqrt(emva.var))[:16])
    assert np.max(snr.get_xdata()) == emva.u_p_sat


@pytest.mark.parametrize("name", ["相机 照片.jpg", "写真_𒀀.png", "cost $5$.png"])
def test_names_draw_without_missing_glyphs(name):
    # pytest turns warnings into errors: a "Glyph ... missing" UserWarning fails this.
    assert plots.plot_nlf(_nlf(), title=name).startswith(b"\x89PNG")
    rep = repeatability([_nlf(), _nlf()], labels=[name, "b"], threshold=0.05)
    plots.plot_repeatability(list(rep.nlfs), [name, "b"])
    assert plots.plot_distances(rep.relative, [name, "b"]).startswith(b"\x89PNG")


def test_safe_text_keeps_what_a_font_has():
    assert plots.safe_text("cost $5$") == r"cost \$5\$"
    assert plots.safe_text("𒀀.png") == "?.png"  # cuneiform: no font here has it
    families, _codes = plots._fonts()
    if len(families) > 1:  # a CJK font is installed: its names are drawn as they are
        assert plots.safe_text("相机") == "相机"
    else:
        assert plots.safe_text("相机") == "??"


def test_thumbnail_outlines_the_blocks(rng):
    img = np.full((600, 800, 3), 0.2)
    jpg = plots.thumbnail(img, np.array([[100, 200, 64]]), width=400)
    assert jpg[:2] == b"\xff\xd8"
    px = cv2.imdecode(np.frombuffer(jpg, np.uint8), cv2.IMREAD_COLOR)[..., ::-1]
    assert px.shape == (300, 400, 3)
    yellow = (px[..., 0] > 180) & (px[..., 1] > 150) & (px[..., 2] < 100)
    rows, cols = np.nonzero(yellow)
    assert (rows.min(), cols.min()) >= (45, 95)  # the block's corner, 64 px at half scale
    assert (rows.max(), cols.max()) <= (85, 135)
    tall = plots.thumbnail(rng.uniform(0, 1, (2000, 500)), width=400)
    assert cv2.imdecode(np.frombuffer(tall, np.uint8), cv2.IMREAD_COLOR).shape[0] <= 360


def test_thumbnail_of_decoded_codes_equals_that_of_normalized_floats():
    # the CLI hands 8- and 16-bit images over as decoded codes
    import numpy as np

    from camnoise.outputs.plots import thumbnail

    g = np.random.default_rng(0)
    u8 = g.integers(0, 256, (120, 160, 3), dtype=np.uint8)
    u16 = u8.astype(np.uint16) * 257
    want = thumbnail(u8 / 255.0)
    assert thumbnail(u8) == want
    assert thumbnail(u16) == want
