import base64
import hashlib
import json
import re

import numpy as np
import pytest

from camnoise._version import __version__
from camnoise.errors import InvalidInputError, ReadError
from camnoise.nlf import N_BINS, NLF, NoiseSamples, PosteriorNLF, StackNLF, bin_centers
from camnoise.outputs import report, tables
from camnoise.outputs.html import text_table

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


def _nlf(c=3, *, with_samples=False, rng=None):
    x = bin_centers()
    sigma = np.stack([0.004 + 0.01 * (i + 1) * np.sqrt(x) for i in range(c)])
    valid = np.zeros((c, N_BINS), bool)
    valid[:, 20:200] = True
    samples = None
    if with_samples:
        rng = np.random.default_rng(5) if rng is None else rng
        n = 600
        ch = rng.integers(0, c, n)
        I = rng.uniform(0.05, 0.95, n)
        true = np.array([np.interp(I[k], x, sigma[ch[k]]) for k in range(n)])
        sg = true * (1 + np.abs(rng.normal(0, 0.3, n)))
        samples = NoiseSamples(I, sg, np.full(n, 400.0), ch, np.full(n, 100.0),
                               channels=("R", "G", "B")[:c] if c == 3 else ("Y",))
    return NLF(x, sigma, valid, channels=("R", "G", "B") if c == 3 else ("Y",), method="test",
               params={"alpha": 1.5}, samples=samples)


def _stack(c=1):
    x = bin_centers()
    sigma = np.full((c, N_BINS), np.nan)
    count = np.zeros((c, N_BINS), np.int64)
    valid = np.zeros((c, N_BINS), bool)
    sel = slice(10, 230)
    sigma[:, sel] = np.sqrt(1e-5 + 2e-4 * x[sel])
    count[:, sel] = 5000
    valid[:, sel] = True
    return StackNLF(x, sigma, sigma * 0.97, sigma * 1.03, count, valid,
                    channels=("Y",) if c == 1 else ("R", "G", "B")[:c], n_frames=50)


# --------------------------------------------------------------------------- JSON
def test_input_record_hashes_file_and_directory(tmp_path):
    f = tmp_path / "a.bin"
    f.write_bytes(b"hello")
    rec = report.input_record(f)
    assert rec["sha256"] == hashlib.sha256(b"hello").hexdigest()
    assert rec["bytes"] == 5
    assert rec["kind"] == "file"
    d = tmp_path / "session"
    d.mkdir()
    (d / "x.txt").write_bytes(b"1")
    (d / "y.txt").write_bytes(b"2")
    r1 = report.input_record(d)
    assert r1["n_files"] == 2
    assert [e["name"] for e in r1["files"]] == ["x.txt", "y.txt"]
    (d / "y.txt").write_bytes(b"3")
    assert report.input_record(d)["sha256"] != r1["sha256"]  # content change detected
    with pytest.raises(ReadError, match="no such file"):
        report.input_record(tmp_path / "missing.png")


def test_document_is_reproducible_json_and_round_trips_the_nlf(tmp_path):
    f = tmp_path / "img.png"
    f.write_bytes(b"\x00" * 10)
    n = _nlf()
    doc = report.make_document("estimate", n, inputs=[f], command=["estimate", str(f)])
    assert doc["schema"] == "camnoise.outputs.report"
    assert doc["schema_version"] == 1
    assert doc["camnoise_version"] == __version__
    assert doc["method"] == "test"
    assert doc["params"] == {"alpha": 1.5}
    assert doc["inputs"][0]["sha256"] == hashlib.sha256(b"\x00" * 10).hexdigest()
    out = report.write_json(tmp_path / "out" / "r.json", doc, protect=[f])
    back = json.loads(out.read_text())
    m = NLF.from_dict(back["result"])
    np.testing.assert_array_equal(m.sigma, n.sigma)
    np.testing.assert_array_equal(m.valid, n.valid)
    assert not list((tmp_path / "out").glob(".*tmp"))  # no temp file left behind


def test_document_nan_becomes_null_and_extra_keys_checked():
    doc = report.make_document("x", {"v": float("nan"), "a": np.array([1.0, np.inf])},
                               extra={"note": "hi"})
    text = json.dumps(doc, allow_nan=False)
    assert json.loads(text)["result"] == {"v": None, "a": [1.0, None]}
    assert doc["note"] == "hi"
    with pytest.raises(InvalidInputError, match="collides"):
        report.make_document("x", {}, extra={"inputs": 1})


def test_write_refuses_to_overwrite_an_input(tmp_path):
    f = tmp_path / "img.json"
    f.write_text("{}")
    with pytest.raises(InvalidInputError, match="refusing to overwrite the input"):
        report.write_json(f, {"a": 1}, protect=[f])
    assert f.read_text() == "{}"


# --------------------------------------------------------------------------- text
def test_valid_ranges_from_mask():
    x = bin_centers()
    v = np.zeros(N_BINS, bool)
    v[10:20] = True
    v[100:101] = True
    r = report.valid_ranges(v, x)
    assert r == [pytest.approx((10 / 256, 20 / 256)), pytest.approx((100 / 256, 101 / 256))]
    assert report.valid_ranges(np.zeros(N_BINS, bool), x) == []


def test_numbers_are_rounded_to_what_their_band_supports():
    from camnoise.outputs.tables import num

    assert num(3.14159, 1.1) == "3.1"  # a band 1.1 wide: one decimal
    assert num(3.14159, 0.011) == "3.142"
    assert num(0.0123456) == "0.0123"  # no band: three digits
    assert num(1234.5, 40) == "1,234"
    assert num(float("nan")) == "–"


def test_nlf_table_content():
    n = _nlf()
    t = "\n".join(["T", *text_table(tables.nlf_table(n, rows=16))])
    lines = t.splitlines()
    assert lines[0] == "T"
    assert lines[1].split() == ["intensity", "σ", "R", "σ", "G", "σ", "B"]
    rows = [ln for ln in lines if re.match(r"^\s*0\.\d{3}\s", ln)]
    assert len(rows) == 16
    # First row is bin 8 (outside valid 20..199): marked '*'.
    first = rows[0].split()
    assert float(first[0]) == pytest.approx(n.intensity[8], abs=1e-3)
    assert first[2] == f"{n.sigma[1, 8]:.5f}*"
    assert "*: extrapolated (no data support)" in t
    dn = "\n".join(text_table(tables.nlf_table(n, truth=n, full_scale=255)))
    assert {"σ R (DN)", "true R", "normalized"} <= set(tables.nlf_table(n, truth=n,
                                                                       full_scale=255).header)
    mid = next(ln.split() for ln in dn.splitlines() if ln.strip().startswith("136.0"))
    assert float(mid[2]) == pytest.approx(255 * n.sigma[0, 136], rel=0.01)
    post = PosteriorNLF(n.intensity, n.sigma, n.sigma * 0.9, n.sigma * 1.1, 0.9, n,
                        channels=n.channels)
    assert "σ R (90 % band)" in tables.nlf_table(post).header


def test_stack_and_comparison_tables():
    from camnoise.outputs.compare import compare

    s = _stack(1)
    t = report.result_section(s, "S", figures=False).table
    assert "measured over 50 frames" in t
    assert "pixels Y" in t
    assert "σ Y (95 % CI)" in t
    assert len(text_table(tables.stack_table(s))) == 1 + 16 + 1  # header, 16 bins, caption
    c = report.result_section(compare(_nlf(1), s), "C", figures=False).table
    assert c.splitlines()[2].split()[:2] == ["channel", "bins"]
    assert c.splitlines()[3].split()[:2] == ["Y", "180"]
    assert "verdict: " in c
    assert "thresholds: agree if relative error <= 15%" in c


# --------------------------------------------------------------------------- plots
def _png_pixels(png: bytes) -> np.ndarray:
    import io

    import matplotlib.image as mpimg

    return mpimg.imread(io.BytesIO(png), format="png")


def test_plot_nlf_writes_png_with_channel_colours(tmp_path):
    n = _nlf()
    png = report.plot_nlf(n, path=tmp_path / "nlf.png", truth=n, title="demo")
    assert png.startswith(PNG_MAGIC)
    assert (tmp_path / "nlf.png").read_bytes() == png
    px = _png_pixels(png)[..., :3]
    red = (px[..., 0] > 0.7) & (px[..., 1] < 0.3) & (px[..., 2] < 0.3)
    blue = (px[..., 2] > 0.6) & (px[..., 0] < 0.3)
    assert red.sum() > 50
    assert blue.sum() > 50


def test_plot_posterior_band_and_samples_and_stack(tmp_path):
    n = _nlf(with_samples=True)
    post = PosteriorNLF(n.intensity, n.sigma, n.sigma * 0.9, n.sigma * 1.1, 0.9, n,
                        channels=n.channels)
    assert report.plot_nlf(post).startswith(PNG_MAGIC)
    assert report.plot_samples(n).startswith(PNG_MAGIC)
    with pytest.raises(InvalidInputError, match="no noise samples"):
        report.plot_samples(_nlf())
    s = _stack(1)
    assert report.plot_stack_vs_single(s, _nlf(1)).startswith(PNG_MAGIC)
    assert report.plot_stack_vs_single(s).startswith(PNG_MAGIC)
    with pytest.raises(InvalidInputError, match="expects an NLF"):
        report.plot_nlf(s)


# --------------------------------------------------------------------------- HTML
def _report_html(tmp_path):
    n = _nlf(with_samples=True)
    sec = report.result_section(n, "T", name="Noise level function <&>", full_scale=255)
    secs = [report.Section("Intro", text="Para one.\n\nPara two."), sec]
    path = tmp_path / "report.html"
    text = report.render_html("camnoise test report", secs, path=path, meta={"image": "a.png"})
    return path, text


def test_html_is_self_contained(tmp_path):
    path, text = _report_html(tmp_path)
    assert path.read_text() == text
    imgs = re.findall(r'src="data:image/png;base64,([A-Za-z0-9+/=]+)"', text)
    assert len(imgs) == 2  # the NLF, and the samples in their collapsed details
    assert all(base64.b64decode(b).startswith(PNG_MAGIC) for b in imgs)
    assert "Noise level function &lt;&amp;&gt;" in text  # escaped
    bare = re.sub(r"data:image/(png|jpeg);base64,[A-Za-z0-9+/=]+", "", text)
    assert "://" not in bare  # no URL, and every image and link is inline or on the page
    assert all(u.startswith(("data:", "#")) for u in re.findall(r'(?:src|href)="([^"]*)"', text))
    assert "default-src 'none'" in text  # the page may fetch nothing
    assert "<p>Para two.</p>" in text
    assert "image: a.png" in text
    assert "<details><summary>Values per intensity</summary>" in text
    assert '<p class="summary">Noise σ ≈ ' in text


def test_the_text_of_a_section_is_its_page_as_text():
    n = _nlf()
    sec = report.result_section(n, "title line", warnings=["MAP solver did not converge"])
    lines = sec.table.splitlines()
    assert lines[0] == "title line"
    assert lines[1] == sec.summary
    assert lines[2] == "warning: MAP solver did not converge"
    assert lines[3] == "  for the numbers: the curve is the best point found, not a solution"
    assert re.search(r"intensity +σ R", sec.table)
    assert ", covering 8–78 % of the range." in sec.summary  # no samples: no patch count


def test_load_result_from_documents(tmp_path):
    n = _nlf()
    p = report.write_json(tmp_path / "a.json", report.make_document("estimate", n))
    np.testing.assert_array_equal(report.load_result(p).sigma, n.sigma)
    s = _stack(1)
    (tmp_path / "nlf.json").write_text(json.dumps({"schema": "x", "stack": s.to_dict()},
                                                  allow_nan=False))
    assert isinstance(report.load_result(tmp_path / "nlf.json"), StackNLF)
    (tmp_path / "bare.json").write_text(n.to_json())
    assert isinstance(report.load_result(tmp_path / "bare.json"), NLF)
    (tmp_path / "bad.json").write_text("{not json")
    with pytest.raises(ReadError, match="not a JSON file"):
        report.load_result(tmp_path / "bad.json")
    (tmp_path / "other.json").write_text('{"a": 1}')
    with pytest.raises(InvalidInputError, match="holds no camnoise result"):
        report.load_result(tmp_path / "other.json")


def test_repeatability_text_and_plot():
    from camnoise.outputs import repeat

    nlfs = [_nlf(1) for _ in range(2)]
    rep = repeat.repeatability(nlfs, labels=["a.png", "b.png"], threshold=0.05)
    t = report.result_section(rep, "R", figures=False).table
    lines = t.splitlines()
    assert lines[0] == "R"
    assert lines[1] == "All 2 shots give the same NLF: every distance is within its threshold."
    assert lines[2].split()[:2] == ["#", "shot"]
    assert lines[3].split() == ["1", "a.png", "0.0", "%", "5.0", "%"]
    assert "threshold: 5.00% (given)" in t
    assert t.endswith("verdict: consistent")
    png = report.plot_repeatability(list(rep.nlfs), rep.labels, outliers=(1,))
    assert png.startswith(PNG_MAGIC)


@pytest.mark.parametrize(("lo", "hi", "wide"), [(0.9, 1.1, False), (0.7, 1.9, True)])
def test_the_sentence_says_what_a_wide_band_means(lo, hi, wide):
    n = _nlf()
    post = PosteriorNLF(n.intensity, n.sigma, lo * n.sigma, hi * n.sigma, 0.9, n,
                        channels=n.channels)
    text = report.result_section(post, "t", figures=False, full_scale=255).summary
    assert f"{255 * n.sigma[:, 128].mean():.3f}".startswith(text.split()[3])  # σ in DN, rounded
    assert " DN at mid-grey (90 %: " in text
    assert ("The band is wide (×2.7)" in text) is wide
