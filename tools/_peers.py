"""Benchmark peers, run through camnoise's estimator plugins (``--method NAME``).

Peers
-----
``skimage``
    The ``skimage`` estimator plugin (:mod:`camnoise.plugins.peers`):
    :func:`skimage.restoration.estimate_sigma` (wavelet MAD, Donoho), one σ
    per channel, i.e. a constant curve.
``ponomarenko``
    The ``colom-buades`` estimator plugin: the Colom–Buades extension of
    Ponomarenko et al. (IPOL 2013, doi:10.5201/ipol.2013.45) from the
    ``ponomarenko`` package (GPL-licensed: never a camnoise dependency).
    Install with::

        apt-get install -y libfftw3-dev
        pip install ponomarenko

    If it is missing the peer is skipped with a message (:func:`available_peers`).

Every peer returns an :class:`camnoise.nlf.NLF` on the shared 256-bin grid, so
errors are computed exactly as for camnoise's own estimate, and any installed
estimator plugin can be benchmarked by its plugin name.
"""

from __future__ import annotations

import sys
from collections.abc import Callable

import numpy as np

from camnoise import plugins
from camnoise.nlf import NLF

__all__ = ["PEERS", "available_peers", "peer_nlf"]

#: Peer name in the benchmarks -> estimator plugin name.
PEERS: dict[str, str] = {"skimage": "skimage", "ponomarenko": "colom-buades"}


def _plugin(name: str) -> str:
    return PEERS.get(name, name)


def _runner(name: str) -> Callable[[np.ndarray], NLF]:
    method = _plugin(name)

    def run(image: np.ndarray) -> NLF:
        return plugins.run_estimator(method, image, rng=0)

    return run


def available_peers(names: list[str] | None = None) -> dict[str, Callable[[np.ndarray], NLF]]:
    """Return the peers that can run here; print a message for each one skipped.

    A peer runs if its plugin loads and estimates a small test image.
    """
    probe = np.clip(0.5 + 0.02 * np.random.default_rng(0).standard_normal((64, 64)), 0, 1)
    out = {}
    for name in names or list(PEERS):
        try:
            plugins.run_estimator(_plugin(name), probe, rng=0)
        except plugins.PluginError as exc:
            print(f"peer {name!r} skipped: {exc}", file=sys.stderr)
            continue
        out[name] = _runner(name)
    return out


def peer_nlf(name: str, image: np.ndarray) -> NLF:
    """Run one peer by name (a benchmark name of :data:`PEERS` or any plugin name)."""
    return _runner(name)(image)
