import base64
import dataclasses
import hashlib
import json
import re
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest

from camnoise._version import __version__
from camnoise.errors import InvalidInputError, ReadError
from camnoise.nlf import N_BINS, NLF, NoiseSamples, PosteriorNLF, StackNLF, bin_centers
from camnoise.outputs import report

CHROMIUM = shutil.which("chromium") or (
    "/usr/bin/chromium" if Path("/usr/bin/chromium").exists() else None
)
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


def test_nlf_table_content():
    n = _nlf()
    t = report.format_nlf_table(n, rows=16, title="T")
    lines = t.splitlines()
    assert lines[0] == "T"
    assert "σ_R" in lines[1]
    assert "σ_B" in lines[1]
    rows = [ln for ln in lines if re.match(r"^\s*0\.\d{4}\s", ln)]
    assert len(rows) == 16
    # First row is bin 8 (outside valid 20..199): marked '*'; its σ_G value is printed.
    first = rows[0].split()
    assert float(first[0]) == pytest.approx(n.intensity[8], abs=1e-4)
    assert first[2] == f"{n.sigma[1, 8]:.5f}*"
    assert f"R: [{20 / 256:.3f}, {200 / 256:.3f}]" in t
    t2 = report.format_nlf_table(n, truth=n)
    assert "RMS 0.00000  max 0.00000" in t2


def test_stack_and_comparison_tables():
    from camnoise.outputs.compare import compare

    s = _stack(1)
    t = report.format_stack_table(s)
    assert "frames: 50" in t
    assert "Y: [0.039, 0.898]" in t
    assert "not valid" not in t
    s3 = _stack(3)  # a bin of many pixels shown as "-" says why
    valid = s3.valid.copy()
    valid[1, 100:120] = False
    t = report.format_stack_table(dataclasses.replace(s3, valid=valid), rows=256)
    assert "-: not valid (fewer pixels than min_pixels_per_bin, or more" in " ".join(t.split())
    c = report.format_comparison(compare(_nlf(1), s), title="C")
    assert "single_Y" in c
    assert "ref_Y" in c
    assert "Y: n_bins=180, l2=" in c
    assert "verdict: " in c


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
    secs = [
        report.Section("Noise level function <&>", text="Para one.\n\nPara two.",
                       table=report.format_nlf_table(n),
                       figures=(report.Figure(report.plot_nlf(n), "NLF"),
                                report.Figure(report.plot_samples(n), "samples"))),
    ]
    path = tmp_path / "report.html"
    text = report.render_html("camnoise test report", secs, path=path, meta={"image": "a.png"})
    return path, text


def test_html_is_self_contained(tmp_path):
    path, text = _report_html(tmp_path)
    assert path.read_text() == text
    imgs = re.findall(r'src="data:image/png;base64,([A-Za-z0-9+/=]+)"', text)
    assert len(imgs) == 2
    assert all(base64.b64decode(b).startswith(PNG_MAGIC) for b in imgs)
    assert "Noise level function &lt;&amp;&gt;" in text  # escaped
    assert "http://" not in text
    assert "https://" not in text
    assert "<p>Para two.</p>" in text
    assert "image: a.png" in text


def _chromium(args, tmp_path):
    if CHROMIUM is None:
        pytest.skip("chromium not installed (Debian package 'chromium'); "
                    "cannot check that the HTML report renders")
    cmd = [CHROMIUM, "--headless", "--no-sandbox", "--disable-gpu",
           "--disable-background-networking", "--disable-component-update", "--disable-sync",
           "--no-first-run", f"--user-data-dir={tmp_path / 'chromium-profile'}", *args]
    return subprocess.run(cmd, capture_output=True, timeout=90, check=False)


def test_html_renders_in_headless_chromium(tmp_path):
    path, text = _report_html(tmp_path)
    # DOM check: a copy with a probe script that records how many images decoded.
    probe = tmp_path / "probe.html"
    probe.write_text(text.replace(
        "</body>",
        "<script>window.addEventListener('load',()=>{const n=[...document.images]"
        ".filter(i=>i.complete&&i.naturalWidth>100).length;"
        "document.body.setAttribute('data-decoded',n);});</script></body>"))
    r = _chromium(["--virtual-time-budget=5000", "--dump-dom", probe.as_uri()], tmp_path)
    dom = r.stdout.decode("utf-8", "replace")
    assert "camnoise test report" in dom
    assert 'data-decoded="2"' in dom, dom[-500:]
    # Screenshot of the report itself: not blank, and the red R curve is visible.
    shot = tmp_path / "shot.png"
    r = _chromium([f"--screenshot={shot}", "--window-size=1200,1600", path.as_uri()], tmp_path)
    assert shot.exists(), r.stderr.decode()[-500:]
    px = _png_pixels(shot.read_bytes())[..., :3]
    assert px.std() > 0.05
    red = (px[..., 0] > 0.7) & (px[..., 1] < 0.3) & (px[..., 2] < 0.3)
    assert red.sum() > 30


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
    t = report.format_repeatability(rep, title="R")
    lines = t.splitlines()
    assert lines[0] == "R"
    assert lines[3].split()[:4] == ["0", "a.png", "-", "0.00%"]
    assert "threshold: 5.00% (given)" in t
    assert t.endswith("verdict: consistent")
    png = report.plot_repeatability(list(rep.nlfs), rep.labels, outliers=(1,))
    assert png.startswith(PNG_MAGIC)
