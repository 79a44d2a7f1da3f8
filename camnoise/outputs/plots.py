"""PNG plots of results and the photo's thumbnail (matplotlib's Agg, imported when drawn).

Each plot returns PNG bytes; given ``path`` it also writes them there, atomically and
never over one of ``protect``.  Curves are solid where data support them, dashed where
extrapolated; σ is in DN when ``full_scale`` is given, else normalized units.
"""

from __future__ import annotations

import functools
import io
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from camnoise._atomic import atomic_write_bytes
from camnoise._typing import PathLike
from camnoise.errors import InvalidInputError
from camnoise.nlf import N_BINS, NLF, PosteriorNLF, StackNLF
from camnoise.outputs.compare import Comparison
from camnoise.outputs.tables import valid_ranges

__all__ = ["figure", "plot_comparison", "plot_distances", "plot_emva", "plot_nlf",
           "plot_repeatability", "plot_samples", "plot_stack_vs_single", "render", "safe_text",
           "thumbnail"]

_CHANNEL_COLOURS = {"R": "#d62728", "G": "#2ca02c", "G1": "#2ca02c", "G2": "#17becf",
                    "Gr": "#2ca02c", "Gb": "#17becf", "B": "#1f77b4", "Y": "#333333",
                    "L": "#333333"}
_CJK_FILES = ("CJK", "DroidSansFallback", "SourceHan", "wqy", "ipag", "uming", "ukai",
              "NotoSansSC", "NotoSansJP", "NotoSansKR", "NotoSansTC")
MAX_POINTS = 3000
"""Scatter plots draw at most this many samples per panel (a seeded subsample)."""


def _colour(name: str, i: int) -> str:
    return _CHANNEL_COLOURS.get(name, f"C{i % 10}")


@functools.lru_cache(maxsize=1)
def _fonts() -> tuple[list[str], frozenset[int]]:
    """Return the font families for names (DejaVu Sans, any CJK font) and the codes they hold."""
    from matplotlib import font_manager as fm
    from matplotlib.ft2font import FT2Font

    paths: list[Any] = [fm.findfont("DejaVu Sans")]
    cjk = sorted(p for p in fm.findSystemFonts() if any(k in Path(p).name for k in _CJK_FILES))
    families = ["DejaVu Sans"]
    if cjk:
        fm.fontManager.addfont(cjk[0])
        families.append(fm.FontProperties(fname=cjk[0]).get_name())
        paths.append(cjk[0])
    return families, frozenset(c for p in paths for c in FT2Font(p).get_charmap())


def safe_text(text: str) -> str:
    """``text`` as matplotlib can draw it: ``$`` escaped, characters no font has as "?"."""
    if not text.isascii():
        codes = _fonts()[1]
        text = "".join(ch if ord(ch) in codes or ch.isspace() else "?" for ch in text)
    return text.replace("$", r"\$")


def figure(width: float, height: float, n: int = 1, *, rows: int = 1, sharey: bool = True,
           fixed: bool = False) -> tuple[Any, list[Any]]:
    """Return ``rows`` × ``n`` panels (sharing σ): constrained, or inch margins (``fixed``)."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(width, height), dpi=100, layout=None if fixed else "constrained")
    FigureCanvasAgg(fig)
    axes = fig.subplots(rows, n, squeeze=False, sharey=sharey).ravel()
    return fig, list(axes)


def render(fig: Any, path: PathLike | None, protect: Sequence[PathLike],
            title: str | None = None, ncols: int = 4) -> bytes:
    """Add the legend below the panels (labels of every panel, once) and the title; PNG."""
    handles: dict[str, Any] = {}
    for ax in fig.axes:
        for h, lab in zip(*ax.get_legend_handles_labels(), strict=True):
            if not lab.startswith("_"):
                handles.setdefault(lab, h)
    fixed = fig.get_layout_engine() is None
    if handles:
        fig.legend(list(handles.values()), [safe_text(k) for k in handles],
                   loc="lower center" if fixed else "outside lower center",
                   ncols=min(ncols, len(handles)), frameon=False,
                   prop={"family": _fonts()[0], "size": 8})
    if fixed:  # inches: y ticks and label, x ones, legend rows, titles, right axis (the layout
        # engine would measure every text once more: 40 % of the drawing)
        (w, h), n = fig.get_size_inches(), len(fig.axes)
        right = 0.7 if any(ax.child_axes for ax in fig.axes) else 0.15
        fig.subplots_adjust(
            left=0.7 / w, right=1 - right / w, bottom=(0.55 + 0.2 * -(-len(handles) // ncols)) / h,
            top=1 - (0.1 + 0.3 * bool(title) + 0.2 * any(ax.get_title() for ax in fig.axes)) / h,
            wspace=0.3 * n / max(w - 0.7 - right - 0.3 * (n - 1), 1.0))
    if title:
        fig.suptitle(safe_text(title), fontsize=10, fontfamily=_fonts()[0])
    from PIL import Image

    fig.canvas.draw()  # to 256 colours: 2.7x smaller PNGs (docs/cli-outputs.md)
    buf = io.BytesIO()
    Image.fromarray(np.asarray(fig.canvas.buffer_rgba())[..., :3]).quantize(256).save(buf, "PNG")
    data = buf.getvalue()
    if path is not None:
        atomic_write_bytes(path, data, protect=tuple(protect))
    return data


def _axes_units(ax: Any, full_scale: float | None, what: str = "σ", first: bool = True
                ) -> float:
    """Label the axes in DN of ``full_scale`` (normalized on the right), else normalized.

    Returns the factor from normalized units to the plotted ones.
    """
    k = float(full_scale) if full_scale else 1.0
    ax.set_xlim(0, k)
    ax.grid(alpha=0.3)
    ax.set_xlabel(f"intensity (DN of {k:g})" if full_scale else "intensity (normalized)")
    if first:
        ax.set_ylabel(f"{what} (DN)" if full_scale else f"{what} (normalized)")
    if full_scale and ax is ax.figure.axes[-1]:
        sec = ax.secondary_yaxis("right", functions=(lambda v: v / k, lambda v: v * k))
        sec.set_ylabel(f"{what} (normalized)")
    return k


def _unsupported(ax: Any, valid: np.ndarray, x: np.ndarray, k: float) -> None:
    """Grey background where no channel has data support (the curve is the prior's).

    Gaps of fewer than 4 bins are not shaded (slivers would only stripe the plot).
    """
    none = ~np.asarray(np.asarray(valid).any(axis=0), dtype=bool)
    runs = [(a, b) for a, b in valid_ranges(none, x) if b - a >= 4 / N_BINS - 1e-9]
    for n, (a, b) in enumerate(runs):
        ax.axvspan(a * k, b * k, color="0.9", lw=0, zorder=0,
                   label="no data: curve from the prior" if n == 0 else None)


def _curve(ax: Any, x: np.ndarray, y: np.ndarray, valid: np.ndarray, colour: str,
           label: str) -> None:
    """Solid where valid, dashed and thin where extrapolated (a grey key in the legend)."""
    if not np.all(valid):
        ax.plot(x, y, color=colour, lw=1.0, ls="--", alpha=0.7)
        ax.plot([], [], color="0.4", lw=1.0, ls="--", label="extrapolated (no data support)")
    ax.plot(x, np.where(valid, y, np.nan), color=colour, lw=1.8, label=label)


def _truth(ax: Any, truth: NLF, c: int, k: float) -> None:
    ax.plot(truth.intensity * k, truth.sigma[c] * k, color="k", ls=":", lw=1.4, label="truth")


def plot_nlf(nlf: NLF | PosteriorNLF, *, path: PathLike | None = None, truth: NLF | None = None,
             title: str | None = None, protect: Sequence[PathLike] = (), is_truth: bool = False,
             full_scale: float | None = None) -> bytes:
    """Plot σ against intensity, every channel on one axis, with a posterior's band.

    A ``truth`` is drawn dotted.  With ``is_truth``, ``nlf`` is itself a known curve
    (a simulated camera's), drawn over all bins without a valid range.
    """
    if isinstance(nlf, PosteriorNLF):
        base, centre, band = nlf.map, nlf.median, (nlf.lower, nlf.upper)
    elif isinstance(nlf, NLF):
        base, centre, band = nlf, nlf.sigma, None
    else:
        msg = f"plot_nlf expects an NLF or PosteriorNLF, got {type(nlf).__name__}"
        raise InvalidInputError(msg)
    fig, (ax,) = figure(6.0, 3.7, fixed=True)
    k = _axes_units(ax, full_scale)
    x = base.intensity * k
    valid = np.ones_like(base.valid) if is_truth else base.valid
    _unsupported(ax, valid, base.intensity, k)
    for c, name in enumerate(base.channels):
        col = _colour(name, c)
        if band is not None:
            ax.fill_between(x, band[0][c] * k, band[1][c] * k, color=col, alpha=0.2, lw=0)
        _curve(ax, x, centre[c] * k, valid[c], col, f"true NLF {name}" if is_truth else name)
        if truth is not None and c < truth.n_channels:
            _truth(ax, truth, c, k)
    if band is not None:
        ax.fill_between([], [], [], color="0.6", alpha=0.4,
                        label=f"{100 * nlf.credibility:.0f} % band")  # type: ignore[union-attr]
    ax.set_ylim(bottom=0)
    return render(fig, path, protect, title)


def plot_samples(nlf: NLF, *, path: PathLike | None = None, title: str | None = None,
                 envelope_bins: int = 64, min_samples: int = 3, protect: Sequence[PathLike] = (),
                 full_scale: float | None = None, rng: int = 0) -> bytes:
    """Plot the noise samples, their lower envelope and the fitted NLF per channel.

    The lower envelope is the minimum σ̂ per bin of ``envelope_bins`` (with ``min_samples``);
    at most :data:`MAX_POINTS` samples per channel are drawn (seeded by ``rng``).

    Raises
    ------
    InvalidInputError
        ``nlf.samples`` is None.
    """
    s = nlf.samples
    if s is None:
        msg = "this NLF carries no noise samples to plot (estimate with the samples kept)"
        raise InvalidInputError(msg)
    fig, axes = figure(3.4 * nlf.n_channels + 0.6, 3.2, nlf.n_channels, fixed=True)
    gen = np.random.default_rng(rng)
    edges = np.linspace(0.0, 1.0, envelope_bins + 1)
    ymax, envs = 0.0, []
    for c, (ax, name) in enumerate(zip(axes, nlf.channels, strict=True)):
        col = _colour(name, c)
        k = _axes_units(ax, full_scale, "σ̂", first=c == 0)
        m = np.flatnonzero(s.channel == c)
        I, sg = s.intensity[m], s.sigma[m]
        show = (gen.choice(m.size, MAX_POINTS, replace=False) if m.size > MAX_POINTS
                else slice(None))
        ax.scatter(I[show] * k, sg[show] * k, s=4, color=col, alpha=0.3, lw=0, rasterized=True,
                   label="samples (a subsample)" if m.size > MAX_POINTS else "samples")
        env = np.full(envelope_bins, np.nan)
        if I.size:
            idx = np.clip(np.searchsorted(edges, I, side="right") - 1, 0, envelope_bins - 1)
            np.fmin.at(env, idx, sg)
            env[np.bincount(idx, minlength=envelope_bins) < min_samples] = np.nan
            ymax = max(ymax, float(np.nanpercentile(sg, 90)))
        envs.append((ax, env * k, k))
        _curve(ax, nlf.intensity * k, nlf.sigma[c] * k, nlf.valid[c], col, f"NLF {name}")
        ymax = max(ymax, float(nlf.sigma[c].max()) * 1.3)
        ax.set_title(name, fontsize=9)
    top = ymax if ymax > 0 else 1.0
    for ax, env, k in envs:
        # The axis shows most samples; an envelope bin above it (no smooth block there) is
        # drawn at the top edge with a marker, not off the axis.
        over = np.isfinite(env) & (env > top * k)
        centres = 0.5 * (edges[1:] + edges[:-1]) * k
        ax.step(centres, np.where(over, top * k, env), where="mid", color="k", lw=1.0,
                label="lower envelope")
        if over.any():
            ax.plot(centres[over], np.full(int(over.sum()), top * k), "k^", ms=4, clip_on=False,
                    label="envelope above the axis")
        ax.set_ylim(0, top * k)
    return render(fig, path, protect, title)


def plot_stack_vs_single(stack: StackNLF, truth: NLF | None = None, *,
                         path: PathLike | None = None, title: str | None = None,
                         protect: Sequence[PathLike] = (), full_scale: float | None = None
                         ) -> bytes:
    """Plot a stack measurement on its valid bins with its interval, and a known NLF dotted.

    ``truth`` (simulated sessions) is matched to the stack's channels by name, else by
    index.
    """
    fig, (ax,) = figure(6.0, 3.7)
    k = _axes_units(ax, full_scale)
    x = stack.intensity * k
    for c, name in enumerate(stack.channels):
        col = _colour(name, c)
        v = stack.valid[c] & np.isfinite(stack.sigma[c])
        lo, hi = (np.where(v, y[c], np.nan) * k for y in (stack.lower, stack.upper))
        ax.fill_between(x, lo, hi, color=col, alpha=0.3, lw=0)
        ax.plot(x, np.where(v, stack.sigma[c], np.nan) * k, ".", color=col, ms=2.5, label=name)
        if truth is not None:
            tc = truth.channel_index(name) if name in truth.channels else (
                c if c < truth.n_channels else None)
            if tc is not None:
                _truth(ax, truth, tc, k)
    ax.fill_between([], [], [], color="0.6", alpha=0.4,
                    label=f"{100 * stack.confidence:.0f} % interval ({stack.n_frames} frames)")
    ax.set_ylim(bottom=0)
    return render(fig, path, protect, title)


def plot_repeatability(nlfs: Sequence[NLF], labels: Sequence[str], *, outliers: Sequence[int] = (),
                       path: PathLike | None = None, title: str | None = None,
                       protect: Sequence[PathLike] = ()) -> bytes:
    """Overlay the NLFs of several shots per channel; outlying shots drawn dashed in red."""
    if not nlfs:
        msg = "plot_repeatability needs at least one NLF"
        raise InvalidInputError(msg)
    names = list(nlfs[0].channels)
    fig, axes = figure(3.4 * len(names) + 0.6, 3.2, len(names))
    bad = set(outliers)
    for c, (ax, name) in enumerate(zip(axes, names, strict=True)):
        _axes_units(ax, None, first=c == 0)
        for i, (n, lab) in enumerate(zip(nlfs, labels, strict=True)):
            y = np.where(n.valid[c], n.sigma[c], np.nan)
            show = lab if len(nlfs) <= 12 else "_"
            if i in bad:
                ax.plot(n.intensity, y, color="#d62728", ls="--", lw=1.6, label=f"{lab} (outlier)")
            else:
                ax.plot(n.intensity, y, color=f"C{i % 10}", lw=1.0, alpha=0.8, label=show)
        ax.set_title(name, fontsize=9)
    axes[0].set_ylim(bottom=0)  # after every panel: the shared axis holds all the data
    return render(fig, path, protect, title, ncols=6)


def plot_distances(relative: np.ndarray, labels: Sequence[str], *, outliers: Sequence[int] = (),
                   thresholds: np.ndarray | None = None, path: PathLike | None = None,
                   protect: Sequence[PathLike] = ()) -> bytes:
    """Heat map of the shots' pairwise relative distances (%); outliers' labels in red.

    With ``thresholds`` (one per shot) each cell is marked ``×`` where the distance
    exceeds the row's threshold.
    """
    d = 100 * np.asarray(relative, dtype=np.float64)
    n = d.shape[0]
    fig, (ax,) = figure(min(3.4 + 0.32 * n, 9.0), min(2.6 + 0.3 * n, 8.0))
    im = ax.imshow(np.where(np.isfinite(d), d, np.nan), cmap="viridis", vmin=0)
    fig.colorbar(im, ax=ax, label="relative distance (%)", shrink=0.9)
    ticks = list(range(n))
    names = [safe_text(s) for s in labels]
    ax.set_xticks(ticks, names, rotation=90, fontsize=7, fontfamily=_fonts()[0])
    ax.set_yticks(ticks, names, fontsize=7, fontfamily=_fonts()[0])
    for i in outliers:
        ax.get_xticklabels()[i].set_color("#d62728")
        ax.get_yticklabels()[i].set_color("#d62728")
    if thresholds is not None and n <= 40:
        over = np.argwhere(np.isfinite(d) & (d > 100 * np.asarray(thresholds)[:, None]))
        ax.plot(over[:, 1], over[:, 0], "x", color="w", ms=min(6, 120 / n), mew=1.2)
    return render(fig, path, protect)


def _band_label(cmp: Comparison, p: int) -> str:
    """Legend of the single-image band: its credibility and the reference bins inside it."""
    label = f"single-image {100 * (cmp.credibility or 0):.0f} % band"
    if cmp.inside is not None and np.isfinite(cmp.inside[p]):
        label += f" ({100 * float(cmp.inside[p]):.0f} % of reference bins inside)"
    return label


def plot_comparison(cmp: Comparison, *, truth: NLF | None = None, path: PathLike | None = None,
                    title: str | None = None, protect: Sequence[PathLike] = (),
                    full_scale: float | None = None) -> bytes:
    """Plot a comparison, one panel per matched channel pair (the paper's Fig. 7d).

    Each panel shows the reference σ with its interval, the single-image curve (dashed
    where extrapolated), a posterior's band, and a known ``truth`` dotted.
    """
    fig, axes = figure(3.4 * len(cmp.pairs) + 0.6, 3.3, len(cmp.pairs))
    for p, (ax, (a, b)) in enumerate(zip(axes, cmp.pairs, strict=True)):
        col = _colour(a, p)
        k = _axes_units(ax, full_scale, first=p == 0)
        x = cmp.intensity * k
        v = cmp.stack_valid[p]
        lo, hi = (np.where(v, y[p], np.nan) * k for y in (cmp.stack_lower, cmp.stack_upper))
        if np.any(np.isfinite(hi) & (hi > lo)):
            ax.fill_between(x, lo, hi, color="0.5", alpha=0.35, lw=0, label="reference interval")
        ax.plot(x, np.where(v, cmp.stack_sigma[p], np.nan) * k, "k.", ms=2.5, label="reference")
        if cmp.lower is not None and cmp.upper is not None:
            ax.fill_between(x, cmp.lower[p] * k, cmp.upper[p] * k, color=col, alpha=0.25, lw=0,
                            label=_band_label(cmp, p) if len(cmp.pairs) == 1 else
                            f"single-image {100 * (cmp.credibility or 0):.0f} % band")
        _curve(ax, x, cmp.estimate[p] * k, cmp.estimate_valid[p], col, f"single image {a}")
        if truth is not None and b in truth.channels:
            _truth(ax, truth, truth.channel_index(b), k)
        ax.set_title(a if a == b else f"{a} vs {b}", fontsize=9)
    axes[0].set_ylim(bottom=0)  # after every panel: the shared axis holds all the data
    return render(fig, path, protect, title)


def plot_emva(emva: Any, *, path: PathLike | None = None, title: str | None = None,
              protect: Sequence[PathLike] = ()) -> bytes:
    """Plot the EMVA 1288 figures of a :class:`~camnoise.stacks.emva.EMVAResult`.

    Left, photon transfer (DN) with the fitted line of slope K and the saturation point;
    right, SNR against photons per pixel with the shot-noise limit √(η μ_p) and the model.
    """
    fig, (ax1, ax2) = figure(10.0, 3.9, 2, sharey=False)
    mu = np.asarray(emva.mean) - np.asarray(emva.dark_mean)
    var = np.asarray(emva.var) - np.asarray(emva.dark_var)
    a, b = (int(v) for v in emva.fit_range)
    used = np.zeros(mu.shape, bool)
    used[a:b + 1] = True
    ax1.plot(mu[~used], var[~used], "o", mfc="none", color="0.5", ms=4, label="steps not fitted")
    ax1.plot(mu[used], var[used], "o", color="C0", ms=4, label="steps in the fit")
    xs = np.array([0.0, float(np.max(mu[used])) if used.any() else float(np.max(mu))])
    ax1.plot(xs, emva.K * xs, "k-", lw=1.2, label=f"K = {emva.K:.4g} ± {emva.K_stderr:.2g} DN/e⁻")
    ax1.axvline(emva.u_y_sat, color="C3", ls="--", lw=1.0, label="saturation")
    ax1.set(xlabel="μ_y − μ_y.dark (DN)", ylabel="σ²_y − σ²_y.dark (DN²)", title="photon transfer")
    photons = np.asarray(emva.photons)
    total = np.sqrt(np.maximum(np.asarray(emva.var), 0))
    ok = (photons > 0) & (mu > 0) & (total > 0) & (photons <= emva.u_p_sat)
    ax2.loglog(photons[ok], mu[ok] / total[ok], "o", color="C0", ms=4, label="measured SNR")
    if ok.any():
        grid = np.geomspace(float(photons[ok].min()), float(photons[ok].max()), 100)
        eta, sd = float(emva.quantum_efficiency), float(emva.sigma_d)
        ax2.loglog(grid, np.sqrt(eta * grid), "k:", lw=1.2, label="ideal √(η μ_p)")
        ax2.loglog(grid, eta * grid / np.sqrt(sd**2 + eta * grid), "C1-", lw=1.0,
                   label=f"model (σ_d = {sd:.3g} e⁻)")
    ax2.set(xlabel="irradiance μ_p (photons/pixel)", ylabel="SNR",
            title="signal-to-noise ratio (up to saturation)")
    for ax in (ax1, ax2):
        ax.grid(alpha=0.3, which="both")
    return render(fig, path, protect, title)


def thumbnail(image: np.ndarray, blocks: np.ndarray | None = None, *, width: int = 400,
              height: int = 360) -> bytes:
    """Return a JPEG thumbnail (at most ``width`` × ``height``) of an image in [0, 1] (or codes).

    ``image`` is (M, N) or (M, N, C), RGB; ``blocks`` (k, 3) are (row, column, side) in its
    pixels, outlined in yellow on a dark edge (where the noise was read).
    """
    import cv2

    a = np.asarray(image)
    # integer images arrive as decoded (8/16-bit codes): scaled by their dtype's maximum
    scale = float(np.iinfo(a.dtype).max) if a.dtype.kind in "ui" else 1.0
    a = a.astype(np.float32) / np.float32(scale)
    a = a[..., None] if a.ndim == 2 else a
    a = np.repeat(a[..., :1], 3, axis=2) if a.shape[2] != 3 else a
    H, W = a.shape[:2]
    f = min(1.0, width / W, height / H)
    step = max(1, int(1 / f) // 2)  # a cheap stride first, then area averaging
    small = cv2.resize(np.ascontiguousarray(a[::step, ::step]),
                       (max(1, round(W * f)), max(1, round(H * f))), interpolation=cv2.INTER_AREA)
    out = np.ascontiguousarray(np.rint(np.clip(small, 0, 1) * 255).astype(np.uint8)[..., ::-1])
    for r, c, b in (np.zeros((0, 3)) if blocks is None else np.asarray(blocks)):
        p0 = (int(c * f) - 1, int(r * f) - 1)
        p1 = (int((c + b) * f) + 1, int((r + b) * f) + 1)
        cv2.rectangle(out, p0, p1, (0, 0, 0), 3)
        cv2.rectangle(out, p0, p1, (0, 230, 255), 1)
    ok, buf = cv2.imencode(".jpg", out, [int(cv2.IMWRITE_JPEG_QUALITY), 85])
    if not ok:  # pragma: no cover - OpenCV failure
        msg = "OpenCV could not encode the thumbnail"
        raise InvalidInputError(msg)
    return bytes(buf)
