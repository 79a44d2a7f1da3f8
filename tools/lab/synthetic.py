"""Simulated raw flat-field stacks of a camera with known gain and read noise.

A raw pixel holding μ electrons reads ``black + K·μ + noise`` DN with
variance ``K²·μ + σ_read²`` (shot noise through the gain K in DN/e⁻, plus
read noise), rounded to integers and clipped at the white level.  In
normalized units of ``white − black`` that is the photon-transfer line
σ² = a·x + b with ``a = K / (white − black)`` and
``b = (σ_read / (white − black))²``.  Frames come as
:class:`camnoise.io.Frame` objects of four CFA planes, like
``read_stack(..., raw_mode="cfa")``.  Flicker multiplies each frame's light
(not its read noise) by a random gain.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from camnoise.io import Frame
from camnoise.stacks.series import SeriesStack
from lab.arrays import RNGLike

__all__ = ["RawCamera", "flat_field_stack", "photon_transfer_series"]

_PLANES = ("R", "G1", "G2", "B")


@dataclass(frozen=True)
class RawCamera:
    """A simulated raw camera (per-plane gain and read noise in DN).

    Parameters
    ----------
    gain : tuple of 4 float
        K per CFA plane, DN per electron.
    read_noise : tuple of 4 float
        σ_read per plane, DN.
    black, white : int
        Black and white level, DN.
    """

    gain: tuple[float, float, float, float] = (0.5, 0.5, 0.5, 0.5)
    read_noise: tuple[float, float, float, float] = (3.0, 3.0, 3.0, 3.0)
    black: int = 600
    white: int = 16383

    @property
    def full_scale(self) -> float:
        """Return white − black, DN."""
        return float(self.white - self.black)

    def line(self) -> tuple[np.ndarray, np.ndarray]:
        """Return the true (a, b) per plane of σ² = a·x + b in normalized units.

        ``b`` includes the rounding to whole DN (1/12 DN²), which the frames carry.
        """
        fs = self.full_scale
        a = np.asarray(self.gain, dtype=np.float64) / fs
        b = (np.asarray(self.read_noise, dtype=np.float64) ** 2 + 1.0 / 12.0) / fs**2
        return a, b

    def at_iso(
        self, iso: float, *, base_iso: float = 100.0, post_gain_noise: float = 1.0
    ) -> RawCamera:
        """Return the camera at another ISO.

        The gain scales with ``iso / base_iso``; so does the read noise before the
        gain, while ``post_gain_noise`` (DN) after it stays.
        """
        f = float(iso) / base_iso
        pre = np.sqrt(np.maximum(np.asarray(self.read_noise) ** 2 - post_gain_noise**2, 0.0))
        rn = np.sqrt((pre * f) ** 2 + post_gain_noise**2)
        return RawCamera(
            gain=tuple(float(g) * f for g in self.gain),  # type: ignore[arg-type]
            read_noise=tuple(float(v) for v in rn),  # type: ignore[arg-type]
            black=self.black,
            white=self.white,
        )


def flat_field_stack(
    camera: RawCamera,
    level: float,
    *,
    n_frames: int,
    plane_shape: tuple[int, int] = (32, 32),
    flicker: float = 0.0,
    exposure: float | None = None,
    rng: RNGLike = None,
    z: np.ndarray | None = None,
) -> list[Frame]:
    """Simulate a stack of flat-field raw frames at ``level`` (normalized units above black).

    Parameters
    ----------
    camera : RawCamera
    level : float
        Mean signal above black as a fraction of ``white − black``.
    n_frames : int
    plane_shape : (rows, cols)
        Pixels per CFA plane.
    flicker : float
        Relative standard deviation of each frame's light (0: stable source).
    exposure : float, optional
        Written into each frame's ``meta["exposure"]``.
    rng : int, Generator or None
    z : ndarray of shape (n_frames, rows, cols, 4), optional
        Standard normal deviates to use instead of drawing them (the same
        noise with and without flicker).

    Returns
    -------
    list of Frame
        uint16 frames with ``offset = black`` and ``scale = 1 / (white − black)``.
    """
    g = np.random.default_rng(rng)
    shape = (n_frames, *plane_shape, 4)
    if z is None:
        z = g.standard_normal(shape)
    gains = 1.0 + flicker * g.standard_normal(n_frames) if flicker else np.ones(n_frames)
    fs = camera.full_scale
    K = np.asarray(camera.gain)
    rn = np.asarray(camera.read_noise)
    frames = []
    for k in range(n_frames):
        mu_dn = gains[k] * level * fs  # mean signal, DN
        sd = np.sqrt(K * mu_dn + rn**2)  # per plane
        x = camera.black + mu_dn + z[k] * sd
        data = np.clip(np.rint(x), 0, camera.white).astype(np.uint16)
        meta = {
            "clip_low": 0,
            "clip_high": camera.white,
            "channels": _PLANES,
            "black_level": camera.black,
            "white_level": camera.white,
        }
        if exposure is not None:
            meta["exposure"] = float(exposure)
        frames.append(Frame(data, float(camera.black), 1.0 / fs, meta))
    return frames


def photon_transfer_series(
    camera: RawCamera,
    isos: tuple[float, ...] = (100.0, 400.0, 1600.0),
    *,
    levels: tuple[float, ...] | None = None,
    n_frames: int = 4,
    plane_shape: tuple[int, int] = (32, 32),
    rng: RNGLike = None,
) -> tuple[list[SeriesStack], dict[float, RawCamera]]:
    """Simulate a flat-field photon-transfer series: exposure steps × ISOs.

    Parameters
    ----------
    camera : RawCamera
        The camera at ISO 100 (see :meth:`RawCamera.at_iso`).
    isos : tuple of float
    levels : tuple of float, optional
        Mean levels (fraction of full scale) of the exposure steps; default
        12 steps from 0.5 % to 120 % (the last ones clip).
    n_frames, plane_shape : stack size
    rng : int, Generator or None

    Returns
    -------
    stacks : list of SeriesStack
        Exposure time proportional to the level (linear sensor).
    cameras : dict
        ISO -> the RawCamera at that ISO (its ``line()`` is the truth).
    """
    g = np.random.default_rng(rng)
    steps = levels or tuple(float(v) for v in np.geomspace(0.005, 1.2, 12))
    out = []
    cams = {}
    for iso in isos:
        cam = camera.at_iso(iso)
        cams[float(iso)] = cam
        for lv in steps:
            t = lv * 100.0 / float(iso) / 100.0  # seconds: the light needs 1/ISO the time
            frames = flat_field_stack(
                cam, lv, n_frames=n_frames, plane_shape=plane_shape, exposure=t, rng=g
            )
            out.append(SeriesStack(float(iso), t, frames, label=f"iso{iso:g}_L{lv:.4f}"))
    return out, cams
