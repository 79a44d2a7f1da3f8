"""How far a single-image estimate can be trusted: texture is not noise.

Per channel ``support``, ``texture``, ``excess``, ``scale`` and ``shared`` each become a
factor in [0, 1] (:data:`LIMITS`); the score is their product, labelled by :data:`HIGH`
/ :data:`LOW`.  Thresholds: ``tools/results/single-image-confidence.md``.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from camnoise.errors import InvalidInputError
from camnoise.nlf import NoiseSamples, bin_centers, expect_dict
from camnoise.single.options import DEFAULT_BLOCK_SIZES

__all__ = [
    "HIGH", "LABELS", "LIMITS", "LOW", "Confidence", "assess_confidence", "confidence_lines",
    "confidence_notes", "confidence_warning",
]

LABELS = ("high", "medium", "low")

#: Per measure, the value where its factor starts to fall below 1 and the value
#: where it reaches 0 (linear in between).  ``support`` rises instead of falls.
LIMITS: dict[str, tuple[float, float]] = {
    "support": (0.20, 0.02),
    "texture": (0.60, 1.00),
    "excess": (2.30, 3.50),
    "scale": (1.30, 2.00),
    "shared": (0.60, 0.90),
}
HIGH = 0.6
"""Scores at or above this are ``"high"``."""
LOW = 0.25
"""Scores below this are ``"low"``: the image cannot tell its texture from noise."""

_WHY = {
    "support": "few intensities measured ({:.0%} of bins)",
    "texture": "{:.0%} of blocks textured across channels",
    "excess": "blocks lie {:.2f}x above the curve (texture, not noise)",
    "scale": "larger blocks read {:.2f}x the noise of smaller ones",
    "shared": "even the least textured blocks are {:.2f} correlated across channels",
}


@dataclass(frozen=True)
class Confidence:
    """Per-channel confidence of a single-image NLF.

    ``score`` in [0, 1] and ``labels`` per channel; ``measures`` the five measures;
    ``reasons`` what lowered the score; ``notes`` messages that are not a lack of confidence.
    """

    channels: tuple[str, ...]
    score: tuple[float, ...]
    labels: tuple[str, ...]
    measures: dict[str, tuple[float, ...]]
    reasons: tuple[tuple[str, ...], ...]
    notes: tuple[str, ...] = ()

    @property
    def label(self) -> str:
        """The lowest label over the channels."""
        return max(self.labels, key=LABELS.index) if self.labels else "low"

    def warning(self) -> str | None:
        """One line when a channel is ``"low"``, else None."""
        low = [c for c, lab in zip(self.channels, self.labels, strict=True) if lab == "low"]
        if not low:
            return None
        k = self.channels.index(low[0])
        why = "; ".join(self.reasons[k]) or "little evidence of noise"
        # texture is named only where its evidence is: blocks far above the curve
        texture = self.measures.get("excess", (0.0,) * (k + 1))[k] > LIMITS["excess"][0]
        end = ("the image may show texture rather than noise" if texture
               else "the curve may be off by 20 % or more")
        return (f"low confidence in channel{'s' if len(low) > 1 else ''} {', '.join(low)}: "
                f"{why}; {end}")

    def repeated(self, channels: tuple[str, ...]) -> Confidence:
        """Return this confidence for identical ``channels`` that one solved channel stands for."""
        n = len(channels)
        return Confidence(
            channels=tuple(channels), score=self.score * n, labels=self.labels * n,
            measures={k: v * n for k, v in self.measures.items()}, reasons=self.reasons * n,
            notes=self.notes,
        )

    def to_dict(self) -> dict[str, Any]:
        """Return a JSON-compatible dict."""
        return {
            "channels": list(self.channels), "score": list(self.score),
            "labels": list(self.labels), "label": self.label,
            "measures": {k: list(v) for k, v in self.measures.items()},
            "reasons": [list(r) for r in self.reasons], "notes": list(self.notes),
        }

    @classmethod
    def from_dict(cls, data: Any) -> Confidence:
        """Rebuild from :meth:`to_dict` output."""
        data = expect_dict(data, "Confidence.from_dict")
        try:
            return cls(
                channels=tuple(str(c) for c in data["channels"]),
                score=tuple(float(v) for v in data["score"]),
                labels=tuple(str(v) for v in data["labels"]),
                measures={str(k): tuple(float(x) for x in v)
                          for k, v in data["measures"].items()},
                reasons=tuple(tuple(str(x) for x in r) for r in data["reasons"]),
                notes=tuple(str(x) for x in data.get("notes", ())),
            )
        except (KeyError, TypeError, ValueError, AttributeError) as exc:
            msg = f"Confidence.from_dict: expected the keys of Confidence.to_dict; {exc!r}"
            raise InvalidInputError(msg) from None


def _factor(name: str, value: float) -> float:
    good, bad = LIMITS[name]
    return float(np.clip((value - bad) / (good - bad), 0.0, 1.0))


def _median_ratio(s: NoiseSamples, sel: np.ndarray, tau: np.ndarray) -> float:
    """Median of σ̂ / σ(I) over the selected samples (NaN without any)."""
    if not sel.any():
        return float("nan")
    curve = np.interp(s.intensity[sel], bin_centers(), tau)
    ok = curve > 0
    if not ok.any():
        return float("nan")
    return float(np.median(s.sigma[sel][ok] / curve[ok]))


def channel_measures(samples: NoiseSamples, kept: NoiseSamples, tau: np.ndarray,
                     valid: np.ndarray, c: int, block_sizes: tuple[int, ...],
                     rho: np.ndarray | None = None) -> dict[str, float]:
    """Return the measures of channel ``c`` (see the module docstring)."""
    n_all = int(np.count_nonzero(samples.channel == c))
    mine = kept.channel == c
    n_kept = int(np.count_nonzero(mine))
    excess = _median_ratio(kept, mine, tau)
    scale = 1.0
    if n_kept and max(block_sizes) > min(block_sizes):
        # Blocks of the smallest size (or smaller, clipped) against blocks of the
        # largest size with at most a tenth of their pixels clipped.
        small = mine & (kept.count <= min(block_sizes) ** 2)
        large = mine & (kept.count >= 0.9 * max(block_sizes) ** 2)
        num, den = _median_ratio(kept, large, tau), _median_ratio(kept, small, tau)
        # no evidence (no blocks of a size, or flat ones of σ̂ = 0) leaves the measure neutral
        if np.isfinite(num) and np.isfinite(den) and den > 0:
            scale = num / den
    shared = 0.0
    if rho is not None and n_all:
        # The channel's noise baseline of the texture test: its 10th percentile of the
        # blocks' cross-channel residual correlation.  Camera noise is weakly correlated
        # between channels; a texture shared by R, G and B correlates every block.
        shared = float(np.percentile(rho[samples.channel == c], 10))
    return {
        "support": float(np.mean(valid)),
        "texture": 1.0 - n_kept / n_all if n_all else 0.0,
        "excess": excess if np.isfinite(excess) else 1.0,
        "scale": scale,
        "shared": shared,
    }


def assess_confidence(samples: NoiseSamples, kept: NoiseSamples, tau: np.ndarray,
                      valid: np.ndarray, channels: tuple[str, ...], *,
                      block_sizes: tuple[int, ...] = DEFAULT_BLOCK_SIZES,
                      rho: np.ndarray | None = None,
                      notes: tuple[str, ...] = ()) -> Confidence:
    """Return the confidence of an estimate from the data the estimator used.

    ``samples`` every block sample, ``kept`` the envelope's; ``tau``, ``valid`` (C, 256);
    ``rho`` (n,) each sample's cross-channel correlation (RGB); ``notes`` passed through.
    """
    tau = np.atleast_2d(np.asarray(tau, dtype=np.float64))
    valid = np.atleast_2d(np.asarray(valid, dtype=bool))
    scores, labels, reasons = [], [], []
    measures: dict[str, list[float]] = {k: [] for k in LIMITS}
    for c in range(tau.shape[0]):
        m = channel_measures(samples, kept, tau[c], valid[c], c, tuple(block_sizes), rho)
        factors = {}
        for k, v in m.items():
            measures[k].append(v)
            factors[k] = _factor(k, v)
        score = float(np.prod(list(factors.values())))
        scores.append(score)
        labels.append("high" if score >= HIGH else "low" if score < LOW else "medium")
        reasons.append(tuple(_WHY[k].format(m[k]) for k, f in factors.items() if f < 1.0))
    return Confidence(
        channels=tuple(channels), score=tuple(scores), labels=tuple(labels),
        measures={k: tuple(v) for k, v in measures.items()}, reasons=tuple(reasons),
        notes=tuple(notes),
    )


def confidence_warning(confidence: dict[str, Any] | None) -> str | None:
    """Return the one-line warning of an ``NLF.confidence`` dict, or None."""
    if not confidence:
        return None
    return Confidence.from_dict(confidence).warning()


def confidence_notes(confidence: dict[str, Any] | None) -> list[str]:
    """Return the plain notes of an ``NLF.confidence`` dict (in-camera processing)."""
    if not confidence:
        return []
    return [str(x) for x in confidence.get("notes", ())]


def confidence_lines(confidence: dict[str, Any] | None) -> list[str]:
    """Lines for a text table: the label and score per channel, then any warning."""
    if not confidence:
        return []
    conf = Confidence.from_dict(confidence)
    cells = ", ".join(f"{c} {lab} ({s:.2f})"
                      for c, lab, s in zip(conf.channels, conf.labels, conf.score, strict=True))
    lines = [f"confidence (texture vs noise): {cells}"]
    why = conf.warning()
    if why is not None:
        lines.append(f"warning: {why}")
    lines.extend(f"note: {x}" for x in conf.notes)
    return lines
