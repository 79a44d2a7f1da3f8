"""Shared helpers of the plugin tests: CLI runs in-process, images of known noise."""

from __future__ import annotations

import io
import json
import textwrap
from pathlib import Path

import numpy as np

from camnoise import plugins
from camnoise.cli import main


def run_cli(*argv: str) -> tuple[int, str, str]:
    out, err = io.StringIO(), io.StringIO()
    rc = main(list(argv), stdout=out, stderr=err)
    return rc, out.getvalue(), err.getvalue()


def run_json(*argv: str) -> dict:
    rc, out, err = run_cli(*argv, "--json")
    assert rc == 0, err
    return json.loads(out)


def noisy_png(path: Path, *, sigma: float = 0.02, seed: int = 1, shape=(96, 128)) -> np.ndarray:
    """16-bit RGB PNG of a ramp plus white noise of std ``sigma``; returns the float image."""
    import cv2

    rng = np.random.default_rng(seed)
    ramp = np.linspace(0.15, 0.85, shape[1])[None, :, None] * np.ones((shape[0], 1, 3))
    img = np.clip(ramp + sigma * rng.standard_normal(ramp.shape), 0, 1)
    q = np.round(img * 65535).astype(np.uint16)
    assert cv2.imwrite(str(path), q[:, :, ::-1])
    return q.astype(np.float64) / 65535.0


def install_fake(site: Path, monkeypatch, dist: str, version: str,
                 entry_points: str, modules: dict[str, str]) -> None:
    """A distribution found by importlib.metadata on ``sys.path`` (as pip would leave it)."""
    info = site / f"{dist.replace('-', '_')}-{version}.dist-info"
    info.mkdir(parents=True)
    (info / "METADATA").write_text(f"Metadata-Version: 2.1\nName: {dist}\nVersion: {version}\n")
    (info / "entry_points.txt").write_text(textwrap.dedent(entry_points))
    for name, text in modules.items():
        (site / f"{name}.py").write_text(textwrap.dedent(text))
    monkeypatch.syspath_prepend(str(site))
    plugins.clear_cache()
