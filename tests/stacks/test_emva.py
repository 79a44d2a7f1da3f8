"""Tests of stacks.emva: EMVA 1288 photon transfer, known truth and the emva1288 package."""

from __future__ import annotations

import gc
import logging
from pathlib import Path

import numpy as np
import pytest

from camnoise.errors import ReadError
from camnoise.stacks.emva import measure_emva, pair_statistics, read_emva_descriptor

cv2 = pytest.importorskip("cv2")

SET = "EMVA1288_ReferenceSet_001_CCD_12Bit"


def emva_dir(shared_data: Path) -> Path:
    d = shared_data / "stacks" / SET
    if not (d / "EMVA1288_Data.txt").exists():
        pytest.skip(f"{d} not in the shared data")
    return d


def test_pair_statistics_analytic():
    a = np.array([[1.0, 3.0], [5.0, 7.0]])
    b = a + np.array([[1.0, -1.0], [1.0, -1.0]]) + 10  # offset is removed by the mean difference
    m, v = pair_statistics(a, b)
    assert m == pytest.approx((a.mean() + b.mean()) / 2)
    assert v == pytest.approx(0.5)  # var(a - b) = 1, / 2


def make_set(tmp_path: Path, K: float, read_dn: float, steps: int, rng) -> Path:
    """A simulated EMVA data set: Poisson electrons, gain K, Gaussian read noise, 12 bit."""
    lines = ["v 3.0", "n 12 64 48"]
    (tmp_path / "images").mkdir()
    dark = 100.0
    for i in range(steps):
        t = 1000.0 * (i + 1)
        electrons = 800.0 * (i + 1)
        photons = electrons / 0.5
        for kind in ("b", "d"):
            lines.append(f"b {t} {photons}" if kind == "b" else f"d {t}")
            for j in range(2):
                e = rng.poisson(electrons, (48, 64)) if kind == "b" else np.zeros((48, 64))
                y = dark + K * e + rng.normal(0, read_dn, (48, 64))
                y = np.clip(np.rint(y), 0, 4095).astype(np.uint16)
                name = f"{kind}_{i:03d}_{j}.png"
                cv2.imwrite(str(tmp_path / "images" / name), y)
                lines.append(f"i images\\{name}")
    p = tmp_path / "EMVA1288_Data.txt"
    p.write_text("# simulated\n" + "\n".join(lines) + "\n")
    return p


def test_simulated_set_recovers_gain_and_dark_noise(tmp_path):
    rng = np.random.default_rng(20261213)
    K, read_dn = 0.25, 3.0
    p = make_set(tmp_path, K, read_dn, 22, rng)  # saturates near 4095 at the top steps
    res = measure_emva(p)
    assert res.K == pytest.approx(K, rel=0.02)
    assert res.sigma_y_dark == pytest.approx(np.sqrt(read_dn**2 + 1 / 12), rel=0.03)
    assert res.quantum_efficiency == pytest.approx(0.5, rel=0.03)
    assert res.dsnu_dn is None  # no spatial stacks in this set
    assert res.prnu_percent is None
    assert res.fit_range[0] == 0
    assert res.fit_range[1] < res.saturation_index
    # the fit stops at 70 % of the dark-corrected saturation signal
    Y = res.mean - res.dark_mean
    assert Y[res.fit_range[1]] <= 0.7 * Y[res.saturation_index] < Y[res.fit_range[1] + 1]
    nlf = res.to_nlf()
    x = nlf.intensity[nlf.valid[0]] * 4095
    expect = np.sqrt(K * (x - 100.0) + read_dn**2 + 1 / 12) / 4095
    np.testing.assert_allclose(nlf.sigma[0][nlf.valid[0]], expect, rtol=0.03)


def test_missing_descriptor(tmp_path):
    with pytest.raises(ReadError, match="no such file"):
        read_emva_descriptor(tmp_path / "none.txt")


@pytest.mark.parametrize(("text", "match"), [
    ("n 12 4 4\nb 10 oops\ni a.png\ni b.png\n", r"d\.txt:2: malformed"),
    ("n 12 4 4\nb 10 5\ni a.png\n", "at least 2 images"),
    ("i a.png\n", "before any"),
])
def test_descriptor_errors(text_file, text, match):
    with pytest.raises(ReadError, match=match):
        read_emva_descriptor(text_file("d.txt", text))


@pytest.mark.shared_data
def test_reference_descriptor_is_parsed(shared_data):
    d = read_emva_descriptor(emva_dir(shared_data) / "EMVA1288_Data.txt")
    assert (d.bits, d.width, d.height, d.version) == (12, 640, 480, "3.0")
    assert len(d.pairs("bright")) == 50
    assert len(d.pairs("dark")) == 50
    assert [len(s.paths) for s in d.stacks("bright")] == [50]
    assert all(p.exists() for s in d.steps for p in s.paths)  # backslashes converted


@pytest.fixture(scope="module")
def reference(shared_data):
    return measure_emva(emva_dir(shared_data) / "EMVA1288_Data.txt")


@pytest.mark.shared_data
def test_reference_matches_readme(reference):
    r = reference
    i10 = int(np.argmin(np.abs(r.mean - 1125)))
    assert r.var[i10] == pytest.approx(327, rel=0.01)
    assert r.dark_var.mean() == pytest.approx(9.5, rel=0.03)
    assert r.K == pytest.approx(0.28, rel=0.01)


def _independent(d: Path) -> dict[str, float]:
    """A separate straightforward implementation: cv2 reads, int64 sums, np.polyfit."""
    lines = [
        ln.split()
        for ln in (d / "EMVA1288_Data.txt").read_text().splitlines()
        if ln and not ln.startswith("#")
    ]
    pts, cur = [], None
    for ln in lines:
        if ln[0] in ("b", "d"):
            cur = [ln[0], float(ln[1]), float(ln[2]) if ln[0] == "b" else 0.0, []]
            pts.append(cur)
        elif ln[0] == "i" and cur is not None:
            cur[3].append(d / ln[1].replace("\\", "/"))
    out_b, out_d = {}, {}
    for kind, t, ph, files in pts:
        if len(files) != 2:
            continue
        a, b = (cv2.imread(str(f), cv2.IMREAD_UNCHANGED).astype(np.int64) for f in files)
        n = a.size
        mean = (a.sum() + b.sum()) / (2 * n)
        diff = a - b
        var = (np.sum(diff * diff) - diff.sum() ** 2 / n) / (2 * n)
        (out_b if kind == "b" else out_d)[t] = (ph, mean, var) if kind == "b" else (mean, var)
    rows = sorted((ph, mean, var, *out_d[t]) for t, (ph, mean, var) in out_b.items())
    ph, mu, var, mud, vard = (np.array(c) for c in zip(*rows, strict=True))
    Y, S = mu - mud, var - vard
    isat = int(np.argmax(var))
    sel = Y <= 0.7 * Y[isat]
    sel[isat:] = False
    K = float(np.sum(Y[sel] * S[sel]) / np.sum(Y[sel] ** 2))
    t_d = np.array(sorted(out_d))
    v_d = np.array([out_d[t][1] for t in t_d])
    s2d = float(np.polyfit(t_d, v_d, 1)[1])
    return {
        "K": K,
        "sigma_y_dark": np.sqrt(s2d),
        "sigma_d": np.sqrt(s2d - 1 / 12) / K,
        "dark": float(mud.mean()),
    }


@pytest.mark.shared_data
def test_reference_agrees_with_independent_numpy_within_1_percent(shared_data, reference):
    ind = _independent(emva_dir(shared_data))
    r = reference
    assert r.K == pytest.approx(ind["K"], rel=0.01)
    assert r.sigma_y_dark == pytest.approx(ind["sigma_y_dark"], rel=0.01)
    assert r.sigma_d == pytest.approx(ind["sigma_d"], rel=0.01)
    x = np.linspace(100, 3000, 30)
    ind_nlf = np.sqrt(ind["K"] * (x - ind["dark"]) + ind["sigma_y_dark"] ** 2)
    np.testing.assert_allclose(r.sigma_dn(x), ind_nlf, rtol=0.01)


@pytest.mark.shared_data
# emva1288 opens the descriptor and the PNGs (PIL) without closing them: its ResourceWarnings
# surface as unraisable-exception warnings; they are the package's, not camnoise's.
@pytest.mark.filterwarnings("ignore::ResourceWarning")
@pytest.mark.filterwarnings("ignore::pytest.PytestUnraisableExceptionWarning")
def test_reference_agrees_with_emva1288_package_within_1_percent(
    shared_data, reference, monkeypatch
):
    emva = pytest.importorskip("emva1288.process", reason="pip install emva1288 for this check")
    # emva1288 1.0.2 calls np.asfarray, removed in NumPy 2.0
    if not hasattr(np, "asfarray"):
        monkeypatch.setattr(
            np, "asfarray", lambda a, dtype=np.float64: np.asarray(a, dtype), raising=False
        )
    d = emva_dir(shared_data)
    parser = emva.ParseEmvaDescriptorFile(str(d / "EMVA1288_Data.txt"), loglevel=logging.ERROR)
    imgs = emva.LoadImageData(parser.images, loglevel=logging.ERROR)
    data = emva.Data1288(imgs.data, loglevel=logging.ERROR)
    ref = emva.Results1288(data.data, loglevel=logging.ERROR)
    del parser, imgs
    gc.collect()  # collect the package's unclosed files while the filters above apply
    r = reference
    assert r.K == pytest.approx(ref.K, rel=0.01)
    assert r.sigma_y_dark == pytest.approx(ref.sigma_y_dark, rel=0.01)
    assert r.sigma_d == pytest.approx(ref.sigma_d, rel=0.01)
    assert r.u_e_sat == pytest.approx(ref.u_e_sat, rel=0.01)
    assert r.quantum_efficiency * 100 == pytest.approx(ref.QE, rel=0.01)
    # fixed-pattern noise from the 50-frame stacks (measure_stack_nlf spatial statistics)
    assert r.dsnu_dn == pytest.approx(ref.DSNU1288_DN(), rel=0.01)
    assert r.dsnu_e == pytest.approx(ref.DSNU1288, rel=0.01)
    assert r.prnu_percent == pytest.approx(ref.PRNU1288, rel=0.01)
    T = data.data["temporal"]
    np.testing.assert_allclose(np.sort(r.var), np.sort(T["s2_y"]), rtol=0.01)
    # the NLF implied by the package's numbers
    x = np.linspace(100, 3000, 30)
    pkg = np.sqrt(ref.K * (x - float(np.mean(T["u_ydark"]))) + ref.sigma_y_dark**2)
    np.testing.assert_allclose(r.sigma_dn(x), pkg, rtol=0.01)
