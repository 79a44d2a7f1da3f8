"""EMVA-style report of a photon-transfer series: table, and the standard's plots per ISO.

Photon transfer, SNR, linearity, and the fitted a and b against ISO.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from camnoise._typing import PathLike
from camnoise.outputs.plots import figure, render
from camnoise.stacks.ptc import colour_of, linearity_error
from camnoise.stacks.series import SeriesResult

__all__ = ["format_series_table", "plot_series"]


def format_series_table(result: SeriesResult, *, title: str = "photon transfer") -> str:
    """Return a text table: per ISO and colour, a and b with standard errors, range, checks."""
    lines = [
        title,
        f"{'ISO':>6} {'plane':>5} {'a (gain)':>22} {'b (read noise²)':>22} "
        f"{'√b':>9} {'points':>6} {'fit range':>15} {'χ²/dof':>7} {'lin. err':>8}",
    ]
    for iso in result.isos:
        for name, f in result.colours[iso].items():
            le = "-" if f.linearity_error_percent is None else f"{f.linearity_error_percent:.2f}%"
            sb = f"{np.sqrt(f.b):.3e}" if f.b > 0 else "<0"
            lines.append(
                f"{iso:6g} {name:>5} {f.a:11.4e} ± {f.a_se:8.2e} {f.b:11.4e} ± {f.b_se:8.2e} "
                f"{sb:>9} {f.n_points:6d} {f.fit_range[0]:7.4f}-{f.fit_range[1]:.4f} "
                f"{f.chi2_reduced:7.2f} {le:>8}"
            )
    lines.append("σ² = a·x + b, x = linear raw level above black in units of white − black")
    lines += [f"note: {n}" for n in result.notes]
    return "\n".join(lines)


def plot_series(result: SeriesResult, path: PathLike | None = None, *, title: str = "",
                protect: Sequence[PathLike] = ()) -> bytes:
    """Plot the EMVA-style figure of a series; PNG bytes (also written to ``path``).

    The SNR panel stops at each fit's saturation (a saturated level carries no SNR).
    """
    from matplotlib import colormaps

    fig, axes = figure(11, 8.5, 2, rows=2, sharey=False)
    ax_ptc, ax_snr, ax_lin, ax_iso = axes
    cmap = colormaps["viridis"]
    n = max(len(result.isos), 1)
    for k, iso in enumerate(result.isos):
        colour = cmap(0.15 + 0.7 * k / max(n - 1, 1))
        for ci, (plane, pts) in enumerate(result.points[iso].items()):
            fit = result.colours[iso][colour_of(plane)]
            label = f"ISO {iso:g}" if ci == 0 else None
            ok = (pts.x > 0) & (pts.var > 0)
            ax_ptc.loglog(pts.x[ok], pts.var[ok], ".", color=colour, ms=3, label=label)
            ok &= pts.x <= fit.saturation
            ax_snr.loglog(pts.x[ok], pts.x[ok] / np.sqrt(pts.var[ok]), ".", color=colour, ms=3)
            if np.isfinite(pts.exposure).any():
                le, _dev = linearity_error(pts.x, pts.exposure, fit.saturation)
                t = np.unique(pts.exposure[np.isfinite(pts.exposure)])
                mu = [float(np.mean(pts.x[pts.exposure == v])) for v in t]
                ax_lin.plot(t, mu, "o-", color=colour, ms=3, lw=0.8)
                if ci == 0 and le is not None:
                    ax_lin.annotate(f"LE {le:.2f} %", (t[-1], mu[-1]), fontsize=7, color=colour)
        for name, fit in result.colours[iso].items():
            xs = np.geomspace(max(fit.fit_range[0], 1e-4), max(fit.saturation, 2e-4), 64)
            v = fit.variance(xs)
            ax_ptc.loglog(xs, np.where(v > 0, v, np.nan), "-", color=colour, lw=0.8)
            ax_ptc.axvline(fit.fit_range[1], color=colour, ls=":", lw=0.6)
            ax_snr.loglog(xs, xs / np.sqrt(np.where(v > 0, v, np.nan)), "-", color=colour, lw=0.8)
            if name == next(iter(result.colours[iso])):
                ax_snr.loglog(xs, np.sqrt(xs / fit.a), "--", color=colour, lw=0.6)
    ax_ptc.set(xlabel="mean level above black (of white − black)", ylabel="temporal variance",
               title="photon transfer (dotted: end of fit range, 70 % of saturation)")
    ax_snr.set(xlabel="mean level above black", ylabel="SNR = mean / σ",
               title="SNR up to saturation (dashed: shot-noise limit √(x/a))")
    ax_lin.set(xlabel="exposure time (s)", ylabel="mean level above black",
               title="linearity (LE: EMVA 1288 linearity error)")
    for name, c in result.curves().items():
        isos = np.asarray(c["iso"])
        ax_iso.errorbar(isos, c["a"], yerr=1.96 * np.asarray(c["a_se"]), fmt="o-", ms=3,
                        label=f"a {name}")
        ax_iso.errorbar(isos, np.abs(c["b"]), yerr=1.96 * np.asarray(c["b_se"]), fmt="s--", ms=3,
                        label=f"|b| {name}")
    ax_iso.set(xscale="log", yscale="log", xlabel="ISO", ylabel="a, |b| (95 % intervals)",
               title="gain a and read-noise variance b against ISO")
    for ax in axes:
        ax.grid(True, which="both", alpha=0.25)
    return render(fig, path, protect, title, ncols=8)
