"""The accuracy protocols of DESIGN.md and their cases, shared by the benchmarks.

(a) Synthetic, the paper's Table 1: CBSD68 images through crf row 59 (the
    paper's crf(60) read 1-based), σs = 0.10, σc = 0.04, RGGB mosaic and
    bilinear demosaic, 8-bit; error = RMS over the 256 bins of estimated minus
    true NLF (:func:`camnoise.model.simulate.true_nlf`), per channel, averaged over
    channels; also L∞.
(b) Real pairs (``real_pairs/nam_cbdnet``): ground truth = std of
    (noisy − mean) binned by the mean's intensity in 32 bins, bins with ≥ 300
    pixels; the 256-bin estimate is rebinned to 32 by averaging; error = the
    pixel-count-weighted mean of |est − gt| / gt; the protocol reports the
    median over pairs.  :func:`real_cases` adds ``real_pairs/cc60_xu2018`` and
    the camera of each pair.
(c) Posterior coverage: BSDS500 images through random saturated DoRF cameras
    (:func:`coverage_cases`), scored against their true NLF.
"""

from __future__ import annotations

import ast
import os
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from camnoise import NLF
from camnoise.model.crf import get_crf, load_crfs
from camnoise.model.simulate import simulate_noise, true_nlf
from lab.files import write_json

REPO = Path(__file__).resolve().parents[2]
DEFAULT_DATA = Path(os.environ.get("CAMNOISE_SHARED_DATA", REPO.parent / "shared" / "data"))

TABLE1_CRF_ROW = 59
TABLE1_SIGMA_S = 0.10
TABLE1_SIGMA_C = 0.04


def keywords(text: str) -> dict[str, Any]:
    """Keyword arguments typed on a tool's command line (``"a=1, b='x'"``) as a dict.

    Each value is a Python literal (number, string, tuple, None, True/False), read by
    :func:`ast.literal_eval`; ``1/32`` and other arithmetic are not literals.

    >>> keywords("max_pixels=None, block_sizes=(16, 32)")
    {'max_pixels': None, 'block_sizes': (16, 32)}
    """
    if not text.strip():
        return {}
    call = ast.parse(f"f({text})", mode="eval").body
    if not isinstance(call, ast.Call) or call.args:
        msg = f"expected k=v pairs separated by commas, got {text!r}"
        raise ValueError(msg)
    return {kw.arg: ast.literal_eval(kw.value) for kw in call.keywords if kw.arg}


def read_rgb(path: Path) -> np.ndarray:
    """Read an 8-bit image as uint8 RGB (M, N, 3)."""
    import cv2

    a = cv2.imread(str(path), cv2.IMREAD_COLOR)
    if a is None:
        msg = f"cannot read {path}"
        raise OSError(msg)
    return np.ascontiguousarray(a[:, :, ::-1])


@dataclass
class Case:
    """One benchmark input: the image, and how to score an NLF on it."""

    name: str
    image: np.ndarray
    score: Callable[[NLF], dict[str, float]]


# --------------------------------------------------------------------------- files
def write_data_file(path: Path, doc: object, summary: str, t0: float) -> None:
    """Write a shipped data file (compact JSON, world-readable); print what it holds."""
    write_json(path, doc, compact=True)
    path.chmod(0o644)
    print(f"wrote {path}: {summary} ({time.perf_counter() - t0:.1f} s)")


def image_files(data: Path, which: str) -> list[Path]:
    """The clean images of ``which``: "cbsd68", or a BSDS500 split ("train", "val", "test")."""
    if which == "cbsd68":
        files = sorted((data / "images" / "CBSD68").glob("*.png"))
    else:
        files = sorted((data / "images" / "BSDS500_images" / which).glob("*.jpg"))
    if not files:
        msg = f"no images for {which!r} under {data / 'images'}"
        raise FileNotFoundError(msg)
    return files


# --------------------------------------------------------------------------- (a) Table 1
def table1_truth() -> NLF:
    """The true NLF of the Table-1 camera (crf row 59, σs 0.10, σc 0.04, demosaiced)."""
    return true_nlf(get_crf(TABLE1_CRF_ROW), TABLE1_SIGMA_S, TABLE1_SIGMA_C, demosaic=True)


def nlf_errors(est: NLF, truth: NLF) -> dict[str, float]:
    """RMS (L2) and max (L∞) over all 256 bins, averaged over channels."""
    d = est.sigma - truth.sigma
    rms = np.sqrt(np.mean(d**2, axis=1))
    mx = np.max(np.abs(d), axis=1)
    return {"rms": float(rms.mean()), "max": float(mx.mean())}


def table1_cases(data: Path, n_images: int, *, seed: int = 60) -> list[Case]:
    """The first ``n_images`` of a seeded random order of CBSD68, with simulated noise."""
    files = sorted((data / "images" / "CBSD68").glob("*.png"))
    if not files:
        msg = f"no CBSD68 images under {data / 'images' / 'CBSD68'}"
        raise FileNotFoundError(msg)
    order = np.random.default_rng(seed).permutation(len(files))[:n_images]
    truth = table1_truth()
    cases = []
    for k, i in enumerate(order):
        clean = read_rgb(files[i])
        noisy = simulate_noise(
            clean, crf=TABLE1_CRF_ROW, sigma_s=TABLE1_SIGMA_S, sigma_c=TABLE1_SIGMA_C,
            demosaic=True, quantize=8, rng=seed * 1000 + k,
        )
        img8 = np.round(noisy * 255).astype(np.uint8)
        cases.append(Case(files[i].stem, img8, lambda est, t=truth: nlf_errors(est, t)))
    return cases


# --------------------------------------------------------------------------- (b) real pairs
def real_pair_gt(noisy: np.ndarray, mean: np.ndarray, *, n_bins: int = 32,
                 min_count: int = 300) -> tuple[np.ndarray, np.ndarray]:
    """Ground truth per channel: σ of (noisy − mean) by the mean's intensity bin.

    Returns ``gt`` (C, n_bins) with NaN in bins under ``min_count`` and the
    pixel counts (C, n_bins).
    """
    n = noisy.astype(np.float64) / 255.0
    m = mean.astype(np.float64) / 255.0
    C = n.shape[2]
    gt = np.full((C, n_bins), np.nan)
    cnt = np.zeros((C, n_bins), dtype=np.int64)
    for c in range(C):
        d = (n[:, :, c] - m[:, :, c]).ravel()
        b = np.clip((m[:, :, c].ravel() * n_bins).astype(np.int64), 0, n_bins - 1)
        cnt[c] = np.bincount(b, minlength=n_bins)
        s1 = np.bincount(b, d, minlength=n_bins)
        s2 = np.bincount(b, d * d, minlength=n_bins)
        ok = cnt[c] >= min_count
        mu = s1[ok] / cnt[c][ok]
        var = (s2[ok] - cnt[c][ok] * mu**2) / (cnt[c][ok] - 1)
        gt[c, ok] = np.sqrt(np.maximum(var, 0.0))
    return gt, cnt


def real_pair_error(est: NLF, gt: np.ndarray, cnt: np.ndarray) -> float:
    """Pixel-weighted mean relative error of the rebinned estimate over GT bins."""
    n_bins = gt.shape[1]
    C = gt.shape[0]
    sig = est.sigma
    if sig.shape[0] == 1 and C > 1:
        sig = np.repeat(sig, C, axis=0)
    reb = sig.reshape(sig.shape[0], n_bins, -1).mean(axis=2)
    ok = np.isfinite(gt) & (gt > 0)
    w = cnt[ok].astype(np.float64)
    return float(np.sum(w * np.abs(reb[ok] - gt[ok]) / gt[ok]) / np.sum(w))


def real_pairs(
    data: Path, n_pairs: int,
) -> Iterator[tuple[str, np.ndarray, np.ndarray, np.ndarray]]:
    """The first ``n_pairs`` real pairs: ``(index, noisy, gt, count)`` (:func:`real_pair_gt`)."""
    root = data / "real_pairs" / "nam_cbdnet"
    noisy_files = sorted((root / "Nam_patches").glob("*_noise.png"))[:n_pairs]
    if not noisy_files:
        msg = f"no real pairs under {root}"
        raise FileNotFoundError(msg)
    for f in noisy_files:
        idx = f.name.split("_")[0]
        noisy = read_rgb(f)
        gt, cnt = real_pair_gt(noisy, read_rgb(root / "Nam_patch_GT" / f"{idx}_gt.png"))
        yield idx, noisy, gt, cnt


def real_pair_cases(data: Path, n_pairs: int) -> list[Case]:
    return [
        Case(f"pair{idx}", noisy, lambda est, g=gt, c=cnt: {"rel": real_pair_error(est, g, c)})
        for idx, noisy, gt, cnt in real_pairs(data, n_pairs)
    ]



#: Phones of ``real_pairs/sidd_small_resized`` by the code in the folder name.
SIDD_PHONES = {"GP": "Google Pixel", "IP": "iPhone 7", "S6": "Samsung Galaxy S6 Edge",
               "N6": "Motorola Nexus 6", "G4": "LG G4"}


def real_cases(data: Path, sets: tuple[str, ...] = ("nam", "cc60"), *, n_bins: int = 32,
               min_count: int = 300, part: tuple[int, ...] | None = None
               ) -> Iterator[tuple[dict[str, str], np.ndarray, np.ndarray, np.ndarray]]:
    """Every real pair of ``sets``: ``(meta, noisy, gt, count)`` (:func:`real_pair_gt`).

    The pairs of :func:`real_pair_images`, with their truth bins.
    """
    for meta, noisy, mean in real_pair_images(data, sets, part=part):
        gt, cnt = real_pair_gt(noisy, mean, n_bins=n_bins, min_count=min_count)
        yield meta, noisy, gt, cnt


def real_pair_images(data: Path, sets: tuple[str, ...] = ("nam", "cc60"), *,
                     part: tuple[int, ...] | None = None
                     ) -> Iterator[tuple[dict[str, str], np.ndarray, np.ndarray]]:
    """Every real pair of ``sets``: ``(meta, noisy, mean)``, uint8 RGB.

    ``"nam"``: ``real_pairs/nam_cbdnet`` (25 pairs, camera unknown); ``"cc60"``:
    ``real_pairs/cc60_xu2018`` (54 pairs, camera and ISO in the names); ``"sidd"``:
    ``real_pairs/sidd_small_resized`` (48 phone pairs, resized to 256×256 by a third
    party; phone and ISO in the folder names).  ``meta["class"]`` is "DSLR" or
    "phone".  ``part`` ``(k, n)`` keeps the k-th of n slices of the pairs, ``(K,)`` the
    pairs from index K on (the sets counted together in the order Nam, CC60, SIDD).
    """
    root = data / "real_pairs"
    nam = sorted((root / "nam_cbdnet" / "Nam_patches").glob("*_noise.png"))
    cc60 = sorted((root / "cc60_xu2018" / "noisy").glob("*.png"))
    sidd = sorted((root / "sidd_small_resized" / "noisy").glob("*.png"))

    def mine(k: int) -> bool:
        if part is not None and len(part) == 1:
            return k >= part[0]
        return part is None or k % part[1] == part[0]

    if "nam" in sets:
        for k, f in enumerate(nam):
            if mine(k):
                idx = f.name.split("_")[0]
                yield ({"set": "nam", "class": "DSLR", "camera": "nam (camera unknown)",
                        "name": idx}, read_rgb(f),
                       read_rgb(root / "nam_cbdnet" / "Nam_patch_GT" / f"{idx}_gt.png"))
    if "cc60" in sets:
        for k, f in enumerate(cc60):
            if mine(len(nam) + k):
                parts = f.stem.split("_")
                iso = parts.index("ISO")
                cam = " ".join(parts[:iso]) + f" ISO{parts[iso + 1]}"
                yield ({"set": "cc60", "class": "DSLR", "camera": cam,
                        "scene": "_".join(parts[:iso + 3]), "name": f.stem}, read_rgb(f),
                       read_rgb(root / "cc60_xu2018" / "mean" / f.name))
    if "sidd" in sets:
        for k, f in enumerate(sidd):
            if mine(len(nam) + len(cc60) + k):
                parts = f.stem.split("_")
                yield ({"set": "sidd", "class": "phone",
                        "camera": f"{SIDD_PHONES.get(parts[2], parts[2])} ISO{int(parts[3])}",
                        "scene": parts[1], "name": f.stem}, read_rgb(f),
                       read_rgb(root / "sidd_small_resized" / "gt" / f.name))


BURST = "stacks/jpeg_burst_canon_s95_iso3200"
"""The compact camera's burst (Canon PowerShot S95, ISO 3200, 9 JPEG frames of 10 MP)."""

BURST_ALIGNED = 6
"""Frames 0-5 of the burst lie within 0.13 px of each other; 6-8 are shifted 1.2-1.4 px."""


def burst_frames(data: Path) -> list[Path]:
    """The compact burst's frame files, sorted."""
    files = sorted((data / BURST).glob("*.JPG"))
    if len(files) < 2:
        msg = f"no burst frames under {data / BURST}"
        raise FileNotFoundError(msg)
    return files


def burst_mean(data: Path) -> tuple[list[np.ndarray], np.ndarray]:
    """The aligned frames (0-5) as floats in [0, 1], each scaled to frame 0's mean
    brightness (the burst drifts by up to 4 %), and their mean."""
    frames = []
    for f in burst_frames(data)[:BURST_ALIGNED]:
        a = read_rgb(f).astype(np.float32) / 255.0
        if frames:
            a = a * (frames[0].mean(axis=(0, 1)) / np.maximum(a.mean(axis=(0, 1)), 1e-6))
        frames.append(a)
    return frames, np.mean(frames, axis=0)


def burst_cases(data: Path, *, frames: int | None = None
                ) -> Iterator[tuple[dict[str, str], np.ndarray, np.ndarray, np.ndarray]]:
    """The compact burst as real cases: ``(meta, frame uint8, gt, count)``, 32 bins.

    The truth is the 9-frame stack (``camnoise.measure_stack_nlf``, phase registration,
    drift corrected; the frame is one of its members), rebinned from 256 to 32 bins by
    averaging its valid bins (a bin with none is NaN); ``count`` the stack's pixels.
    ``frames`` keeps the first that many frames as cases.
    """
    import camnoise

    files = burst_frames(data)
    stack = camnoise.measure_stack_nlf(
        [str(f) for f in files], camnoise.StackOptions(registration="phase", drift="correct"))
    sig = np.where(stack.valid, stack.sigma, np.nan).reshape(stack.sigma.shape[0], 32, -1)
    cnt = np.where(stack.valid, stack.count, 0).reshape(sig.shape).sum(axis=2)
    n_ok = np.isfinite(sig).sum(axis=2)
    gt = np.where((cnt >= 300) & (n_ok > 0),
                  np.nansum(np.nan_to_num(sig), axis=2) / np.maximum(n_ok, 1), np.nan)
    for f in files[:frames]:
        yield ({"set": "s95", "class": "compact", "camera": "Canon PowerShot S95 ISO3200",
                "name": f.stem}, read_rgb(f), gt, cnt)


def camera_of(meta: dict[str, Any]) -> str:
    """The camera body of a real pair (the cross-validation fold): ISO dropped."""
    return str(meta.get("camera", "?")).split(" ISO")[0]


def class_of(meta: dict[str, Any]) -> str:
    """The camera class of a case: "DSLR", "phone", "compact", or "synthetic"."""
    if "class" in meta:
        return str(meta["class"])
    return {"nam": "DSLR", "cc60": "DSLR", "sidd": "phone", "s95": "compact"}.get(
        str(meta.get("set")), "synthetic")


# --------------------------------------------------------------------------- (c) coverage
#: σs and σc ranges of the coverage cases: the paper's grid (camnoise.model.prior).
COVERAGE_SIGMA_S = (0.0, 0.16)
COVERAGE_SIGMA_C = (0.01, 0.06)


def coverage_cases(data: Path, split: str, n: int, seed: int
                   ) -> Iterator[tuple[str, np.ndarray, NLF, dict[str, Any]]]:
    """``n`` seeded synthetic cases: ``(name, noisy uint8 image, true NLF, camera)``.

    Clean BSDS500 ``split`` images through :func:`camera_cases`.
    """
    files = image_files(data, split)
    return camera_cases([f.stem for f in files], lambda i: read_rgb(files[i]), n, seed)


def camera_cases(names: list[str], load: Callable[[int], np.ndarray], n: int, seed: int
                 ) -> Iterator[tuple[str, np.ndarray, NLF, dict[str, Any]]]:
    """``n`` seeded cases of the clean images ``load(i)`` (named ``names[i]``).

    Each through a random saturated DoRF curve and random σs, σc
    (:data:`COVERAGE_SIGMA_S`, :data:`COVERAGE_SIGMA_C`), RGGB mosaic, bilinear demosaic,
    8-bit; only the images drawn are loaded.
    """
    g = np.random.default_rng(seed)
    order = g.permutation(len(names))[:n]
    rows = load_crfs().saturated_rows
    for k, i in enumerate(order):
        crf = int(g.choice(rows))
        ss = float(g.uniform(*COVERAGE_SIGMA_S))
        sc = float(g.uniform(*COVERAGE_SIGMA_C))
        noisy = simulate_noise(load(int(i)), crf=crf, sigma_s=ss, sigma_c=sc,
                               demosaic=True, quantize=8, rng=seed * 10007 + k)
        img8 = np.rint(noisy * 255).astype(np.uint8)
        truth = true_nlf(crf, ss, sc, demosaic=True)
        yield names[int(i)], img8, truth, {"crf": crf, "sigma_s": ss, "sigma_c": sc}


# --------------------------------------------------------------------------- timing
def timed(fn: Callable[[], NLF], repeats: int, *, warmup: bool = True) -> tuple[NLF, float]:
    """Run ``fn`` ``repeats`` times; return the last result and the median wall time.

    With ``warmup`` one untimed call comes first (lazy imports, caches).
    """
    ts = []
    out = fn() if warmup else None
    for _ in range(max(1, repeats)):
        t = time.perf_counter()
        out = fn()
        ts.append(time.perf_counter() - t)
    assert out is not None
    return out, float(np.median(ts))


def timed_cpu(fn: Callable[[], object]) -> tuple[float, float]:
    """Wall and process CPU seconds of one call of ``fn``."""
    t0, c0 = time.perf_counter(), time.process_time()
    fn()
    return time.perf_counter() - t0, time.process_time() - c0


def pareto(points: list[tuple[float, float]]) -> list[int]:
    """Indices of the points on the (time, error) Pareto front, fastest first."""
    order = sorted(range(len(points)), key=lambda i: (points[i][0], points[i][1]))
    front, best = [], np.inf
    for i in order:
        if points[i][1] < best:
            front.append(i)
            best = points[i][1]
    return front
