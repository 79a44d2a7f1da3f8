"""PNG plots of results (matplotlib with the Agg backend, imported inside the functions).

Each plot returns the PNG bytes; given ``path`` it also writes them there,
atomically and never over one of ``protect``.  Intensities and σ are in
normalized units of the input's full scale ([0, 1]).
"""

from __future__ import annotations

import io
from collections.abc import Sequence
from typing import Any

import numpy as np

from camnoise._atomic import atomic_write_bytes
from camnoise._typing import PathLike
from camnoise.errors import InvalidInputError
from camnoise.nlf import NLF, PosteriorNLF, StackNLF
from camnoise.outputs.compare import Comparison
from camnoise.outputs.tables import valid_ranges

__all__ = ["plot_comparison", "plot_emva", "plot_nlf", "plot_repeatability", "plot_samples",
           "plot_stack_vs_single"]

_CHANNEL_COLOURS = {"R": "#d62728", "G": "#2ca02c", "G1": "#2ca02c", "G2": "#17becf",
                    "Gr": "#2ca02c", "Gb": "#17becf", "B": "#1f77b4", "Y": "#333333",
                    "L": "#333333"}


_MAX_SCATTER = 1500
"""Samples drawn per channel by :func:`plot_samples`."""


def _colour(name: str, i: int) -> str:
    return _CHANNEL_COLOURS.get(name, f"C{i % 10}")


def _pyplot() -> Any:
    import matplotlib

    matplotlib.use("Agg", force=True)
    import matplotlib.pyplot as plt

    return plt


def _style_axis(ax: Any, title: str) -> None:
    """Give one channel's NLF axis its title, the [0, 1] intensity range and a grid."""
    ax.set_title(title)
    ax.set_xlim(0, 1)
    ax.set_xlabel("intensity (normalized)")
    ax.grid(alpha=0.3)


def _fig_bytes(fig: Any, path: PathLike | None, protect: Sequence[PathLike]) -> bytes:
    # One draw: fixed margins (_margins) instead of bbox_inches="tight", which draws twice.
    plt = _pyplot()
    buf = io.BytesIO()
    try:
        fig.savefig(buf, format="png", dpi=100)
    finally:
        plt.close(fig)
    data = buf.getvalue()
    if path is not None:
        atomic_write_bytes(path, data, protect=tuple(protect))
    return data


def _margins(fig: Any, title: str | None) -> None:
    """Set fixed margins in inches (room for tick labels, axis titles and the figure's title)."""
    w, h = fig.get_size_inches()
    top = 0.35 + (0.3 if title else 0.0)
    fig.subplots_adjust(left=0.75 / w, right=1 - 0.15 / w, bottom=0.5 / h, top=1 - top / h,
                        wspace=0.15, hspace=0.45)
    if title:
        fig.suptitle(title, y=1 - 0.08 / h, va="top")


def _subplots(n: int, *, title: str | None) -> tuple[Any, list[Any]]:
    plt = _pyplot()
    cols = min(n, 4)
    rows = -(-n // cols)
    fig, axes = plt.subplots(rows, cols, figsize=(3.6 * cols, 3.0 * rows + 0.6), squeeze=False,
                             sharey=True)
    _margins(fig, title)
    flat = list(axes.ravel())
    for ax in flat[n:]:
        ax.set_visible(False)
    return fig, flat[:n]


def _shade_valid(ax: Any, valid: np.ndarray, intensity: np.ndarray, colour: str,
                 label: str | None) -> None:
    for k, (a, b) in enumerate(valid_ranges(valid, intensity)):
        ax.axvspan(a, b, color=colour, alpha=0.08, lw=0, label=label if k == 0 else None)


def _split_plot(ax: Any, x: np.ndarray, y: np.ndarray, valid: np.ndarray, colour: str,
                label: str) -> None:
    """Solid where valid, dashed where extrapolated (named in the legend when present)."""
    yv = np.where(valid, y, np.nan)
    extrapolated = not bool(np.all(valid))
    ax.plot(x, y, color=colour, lw=1.0, ls="--", alpha=0.6,
            label="extrapolated (no data support)" if extrapolated else None)
    ax.plot(x, yv, color=colour, lw=1.8, label=label)


def _plot_truth(ax: Any, truth: NLF, c: int) -> None:
    """Draw channel ``c`` of the true NLF as a dotted black line."""
    ax.plot(truth.intensity, truth.sigma[c], color="k", ls=":", lw=1.4, label="truth")


def _finish_sigma(fig: Any, axes: list[Any], path: PathLike | None,
                  protect: Sequence[PathLike]) -> bytes:
    """Label the σ axis of the first panel, add its legend and render the figure."""
    axes[0].set_ylabel("noise σ (normalized)")
    axes[0].set_ylim(bottom=0)
    axes[0].legend(fontsize=7, loc="best")
    return _fig_bytes(fig, path, protect)


def plot_nlf(nlf: NLF | PosteriorNLF, *, path: PathLike | None = None, truth: NLF | None = None,
             title: str | None = None, protect: Sequence[PathLike] = (), is_truth: bool = False
            ) -> bytes:
    """Plot σ against intensity, one panel per channel, valid range shaded.

    A posterior adds its credible band around the median; a ``truth`` is
    drawn dotted.  With ``is_truth``, ``nlf`` is itself a known curve (a
    simulated camera's), drawn over all bins without a valid range.
    """
    band: tuple[np.ndarray, np.ndarray] | None
    if isinstance(nlf, PosteriorNLF):
        base, centre, band = nlf.map, nlf.median, (nlf.lower, nlf.upper)
        cred = float(nlf.credibility)
    elif isinstance(nlf, NLF):
        base, centre, band, cred = nlf, nlf.sigma, None, 0.0
    else:
        msg = f"plot_nlf expects an NLF or PosteriorNLF, got {type(nlf).__name__}"
        raise InvalidInputError(msg)
    x = base.intensity
    fig, axes = _subplots(base.n_channels, title=title)
    for c, (ax, name) in enumerate(zip(axes, base.channels, strict=True)):
        col = _colour(name, c)
        if is_truth:
            ax.plot(x, centre[c], color=col, lw=1.8, label="true NLF")
            _style_axis(ax, name)
            continue
        _shade_valid(ax, base.valid[c], x, col, "valid range")
        if band is not None:
            ax.fill_between(x, band[0][c], band[1][c], color=col, alpha=0.25, lw=0,
                            label=f"{100 * cred:.0f}% band")
        _split_plot(ax, x, centre[c], base.valid[c], col,
                    "posterior median" if band is not None else f"estimate ({base.method})")
        if truth is not None and c < truth.n_channels:
            _plot_truth(ax, truth, c)
        _style_axis(ax, name)
    return _finish_sigma(fig, axes, path, protect)


def plot_samples(nlf: NLF, *, path: PathLike | None = None, title: str | None = None,
                 envelope_bins: int = 64, min_samples: int = 3, protect: Sequence[PathLike] = ()
                ) -> bytes:
    """Plot the noise samples, their lower envelope and the fitted NLF per channel.

    The lower envelope is the minimum sample σ̂ per intensity bin (of
    ``envelope_bins`` bins, drawn where a bin holds at least ``min_samples``
    samples): texture only adds variance, so it bounds the NLF from above
    where some segment is truly smooth.

    Raises
    ------
    InvalidInputError
        ``nlf.samples`` is None.
    """
    s = nlf.samples
    if s is None:
        msg = "this NLF carries no noise samples to plot (estimate with the samples kept)"
        raise InvalidInputError(msg)
    fig, axes = _subplots(nlf.n_channels, title=title)
    edges = np.linspace(0.0, 1.0, envelope_bins + 1)
    centres = 0.5 * (edges[1:] + edges[:-1])
    ymax = 0.0
    envs: list[tuple[Any, np.ndarray]] = []
    for c, (ax, name) in enumerate(zip(axes, nlf.channels, strict=True)):
        col = _colour(name, c)
        m = s.channel == c
        I, sg = s.intensity[m], s.sigma[m]
        # a subsample of evenly spaced samples is drawn (the envelope uses them all)
        few = np.linspace(0, I.size - 1, min(I.size, _MAX_SCATTER)).astype(np.int64)
        ax.scatter(I[few], sg[few], s=4, color=col, alpha=0.25, lw=0, rasterized=True,
                   label=f"samples ({m.sum()})")
        if I.size:
            idx = np.clip(np.searchsorted(edges, I, side="right") - 1, 0, envelope_bins - 1)
            env = np.full(envelope_bins, np.nan)
            np.fmin.at(env, idx, sg)
            env[np.bincount(idx, minlength=envelope_bins) < min_samples] = np.nan
            ymax = max(ymax, float(np.nanpercentile(sg, 90)) if sg.size else 0.0)
            # The axis shows most samples, not the largest; an envelope bin above it (a bin
            # with no smooth segment) is drawn at the top edge with a marker, not off the axis.
            envs.append((ax, env))
        _split_plot(ax, nlf.intensity, nlf.sigma[c], nlf.valid[c], col, "NLF")
        ymax = max(ymax, float(nlf.sigma[c].max()) * 1.3)
        _style_axis(ax, name)
    top = ymax if ymax > 0 else max((float(np.nanmax(e)) for _, e in envs
                                     if np.isfinite(e).any()), default=1.0) * 1.1
    for ax, env in envs:
        over = np.isfinite(env) & (env > top)
        ax.step(centres, np.where(over, top, env), where="mid", color="k", lw=1.0,
                label="lower envelope")
        if over.any():
            ax.plot(centres[over], np.full(int(over.sum()), top), "k^", ms=4, clip_on=False,
                    label="envelope above the axis")
    axes[0].set_ylabel("σ̂ (normalized)")
    axes[0].set_ylim(0, top)
    axes[0].legend(fontsize=7, loc="best")
    return _fig_bytes(fig, path, protect)


def plot_stack_vs_single(stack: StackNLF, truth: NLF | None = None, *,
                         path: PathLike | None = None, title: str | None = None,
                         protect: Sequence[PathLike] = ()) -> bytes:
    """Plot a stack measurement on its valid bins with its interval, and a known NLF dotted.

    ``truth`` (simulated sessions) is matched to the stack's channels by name,
    else by index.
    """
    fig, axes = _subplots(len(stack.channels), title=title)
    x = stack.intensity
    for c, (ax, name) in enumerate(zip(axes, stack.channels, strict=True)):
        v = stack.valid[c] & np.isfinite(stack.sigma[c])
        lo, hi = (np.where(v, y[c], np.nan) for y in (stack.lower, stack.upper))
        ax.fill_between(x, lo, hi, color="0.5", alpha=0.35, lw=0,
                        label=f"stack {100 * stack.confidence:.0f}% CI")
        ax.plot(x, np.where(v, stack.sigma[c], np.nan), "k.", ms=2.5,
                label=f"stack ({stack.n_frames} frames)")
        if truth is not None:
            tc = truth.channel_index(name) if name in truth.channels else (
                c if c < truth.n_channels else None)
            if tc is not None:
                _plot_truth(ax, truth, tc)
        _style_axis(ax, name)
    return _finish_sigma(fig, axes, path, protect)


def plot_repeatability(nlfs: Sequence[NLF], labels: Sequence[str], *, outliers: Sequence[int] = (),
                       path: PathLike | None = None, title: str | None = None,
                       protect: Sequence[PathLike] = ()) -> bytes:
    """Overlay the NLFs of several shots per channel; outlying shots drawn dashed in red."""
    if not nlfs:
        msg = "plot_repeatability needs at least one NLF"
        raise InvalidInputError(msg)
    names = list(nlfs[0].channels)
    fig, axes = _subplots(len(names), title=title)
    bad = set(outliers)
    for c, (ax, name) in enumerate(zip(axes, names, strict=True)):
        for i, (n, lab) in enumerate(zip(nlfs, labels, strict=True)):
            y = np.where(n.valid[c], n.sigma[c], np.nan)
            if i in bad:
                ax.plot(n.intensity, y, color="#d62728", ls="--", lw=1.6, label=f"{lab} (outlier)")
            else:
                ax.plot(n.intensity, y, color=f"C{i % 10}", lw=1.0, alpha=0.8, label=lab)
        _style_axis(ax, name)
    axes[0].set_ylabel("noise σ (normalized)")
    axes[0].set_ylim(bottom=0)
    if len(nlfs) <= 12:
        axes[0].legend(fontsize=6, loc="best")
    return _fig_bytes(fig, path, protect)


def _band_label(cmp: Comparison, p: int) -> str:
    """Legend of the single-image band: its credibility and the reference bins inside it."""
    label = f"single-image {100 * (cmp.credibility or 0):.0f} % band"
    if cmp.inside is not None and np.isfinite(cmp.inside[p]):
        label += f" ({100 * float(cmp.inside[p]):.0f} % of reference bins inside)"
    return label


def plot_comparison(cmp: Comparison, *, truth: NLF | None = None, path: PathLike | None = None,
                    title: str | None = None, protect: Sequence[PathLike] = ()) -> bytes:
    """Plot a comparison, one panel per matched channel pair (the paper's Fig. 7d).

    Each panel shows the reference σ with its interval, the single-image
    curve (solid where supported by data, dashed where extrapolated) and,
    for a posterior, its band, labelled with the fraction of the reference's
    bins inside it; a known ``truth`` is drawn dotted.
    """
    x = cmp.intensity
    fig, axes = _subplots(len(cmp.pairs), title=title)
    for p, (ax, (a, b)) in enumerate(zip(axes, cmp.pairs, strict=True)):
        col = _colour(a, p)
        v = cmp.stack_valid[p]
        lo, hi = (np.where(v, y[p], np.nan) for y in (cmp.stack_lower, cmp.stack_upper))
        if np.any(np.isfinite(hi) & (hi > lo)):
            ax.fill_between(x, lo, hi, color="0.5", alpha=0.35, lw=0, label="reference interval")
        ax.plot(x, np.where(v, cmp.stack_sigma[p], np.nan), "k.", ms=2.5, label=f"reference {b}")
        if cmp.lower is not None and cmp.upper is not None:
            ax.fill_between(x, cmp.lower[p], cmp.upper[p], color=col, alpha=0.25, lw=0,
                            label=_band_label(cmp, p))
        _split_plot(ax, x, cmp.estimate[p], cmp.estimate_valid[p], col, f"single image {a}")
        if truth is not None and b in truth.channels:
            _plot_truth(ax, truth, truth.channel_index(b))
        _style_axis(ax, a if a == b else f"{a} vs {b}")
    return _finish_sigma(fig, axes, path, protect)


def plot_emva(emva: Any, *, path: PathLike | None = None, title: str | None = None,
              protect: Sequence[PathLike] = ()) -> bytes:
    """Plot the EMVA 1288 figures of a :class:`~camnoise.stacks.emva.EMVAResult`.

    Left, photon transfer: σ²_y − σ²_y.dark against μ_y − μ_y.dark (DN) with
    the fitted line of slope K and the saturation point.  Right, SNR against
    irradiance (photons per pixel), with the shot-noise limit √(η μ_p).
    """
    plt = _pyplot()
    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(10.5, 4.5))
    _margins(fig, title)
    fig.subplots_adjust(left=0.09, right=0.98)  # labels on both panels
    mu = np.asarray(emva.mean) - np.asarray(emva.dark_mean)
    var = np.asarray(emva.var) - np.asarray(emva.dark_var)
    a, b = (int(v) for v in emva.fit_range)
    used = np.zeros(mu.shape, bool)
    used[a:b + 1] = True
    ax1.plot(mu[~used], var[~used], "o", mfc="none", color="0.5", ms=4, label="steps")
    ax1.plot(mu[used], var[used], "o", color="C0", ms=4, label="steps in the fit")
    xs = np.array([0.0, float(np.max(mu[used])) if used.any() else float(np.max(mu))])
    ax1.plot(xs, emva.K * xs, "k-", lw=1.2,
             label=f"K = {emva.K:.4g} ± {emva.K_stderr:.2g} DN/e⁻")
    ax1.axvline(emva.u_y_sat, color="C3", ls="--", lw=1.0,
                label=f"saturation {emva.u_y_sat:.4g} DN")
    ax1.set(xlabel="μ_y − μ_y.dark (DN)", ylabel="σ²_y − σ²_y.dark (DN²)",
            title="photon transfer")
    ax1.grid(alpha=0.3)
    ax1.legend(fontsize=7, loc="best")
    photons = np.asarray(emva.photons)
    total = np.sqrt(np.maximum(np.asarray(emva.var), 0))
    ok = (photons > 0) & (mu > 0) & (total > 0)
    ax2.loglog(photons[ok], mu[ok] / total[ok], "o", color="C0", ms=4, label="measured SNR")
    if ok.any():
        grid = np.geomspace(float(photons[ok].min()), float(photons[ok].max()), 100)
        eta, sd = float(emva.quantum_efficiency), float(emva.sigma_d)
        ax2.loglog(grid, np.sqrt(eta * grid), "k:", lw=1.2, label="ideal √(η μ_p)")
        ax2.loglog(grid, eta * grid / np.sqrt(sd**2 + eta * grid), "C1-", lw=1.0,
                   label=f"model (σ_d = {sd:.3g} e⁻)")
    ax2.axvline(emva.u_p_sat, color="C3", ls="--", lw=1.0, label="saturation")
    ax2.set(xlabel="irradiance μ_p (photons/pixel)", ylabel="SNR",
            title="signal-to-noise ratio")
    ax2.grid(alpha=0.3, which="both")
    ax2.legend(fontsize=7, loc="best")
    return _fig_bytes(fig, path, protect)
