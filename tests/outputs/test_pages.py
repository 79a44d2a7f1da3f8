"""Every kind of report, rendered in headless Chromium as a reader's browser shows it.

Each page must fit 1280 px without horizontal scrolling, load every image, raise no
console error (nor any blocked fetch: the page may load nothing), give its sentence per
image, and sort its table on a click.  A 10-image report is at most 3 MB and names no
external URL.  The pages come from the commands (estimate, report) and from the page
builders on results of known content (posterior, stack session, comparison,
repeatability, batch index).
"""

import html
import json
import re
import shutil
import subprocess
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

from camnoise import cli
from camnoise.nlf import N_BINS, NLF, PosteriorNLF, StackNLF, bin_centers
from camnoise.outputs import report
from camnoise.outputs.compare import compare
from camnoise.outputs.demo import make_scene
from camnoise.outputs.repeat import repeatability

CHROMIUM = shutil.which("chromium") or (
    "/usr/bin/chromium" if Path("/usr/bin/chromium").exists() else None)
N_IMAGES = 10

# Runs first in <head>: records script errors, console errors and blocked fetches.
_HEAD = ("<script>window.__e=[];addEventListener('error',e=>__e.push('error: '+e.message));"
         "addEventListener('securitypolicyviolation',e=>__e.push('blocked: '+e.blockedURI));"
         "const _ce=console.error;console.error=(...a)=>{__e.push(a.join(' '));_ce(...a)};"
         "</script>")
# Runs last: page width, images decoded; in the first sortable table, the header of the
# column with the most distinct values clicked twice.
_END = """<script>addEventListener('load',()=>{const d=document.body.dataset,
im=[...document.images];d.scroll=document.documentElement.scrollWidth;d.images=im.length;
d.loaded=im.filter(i=>i.complete&&i.naturalWidth>0).length;
const t=document.querySelector('table.sortable');if(t){const h=t.tHead.rows[0].cells,
v=c=>[...t.tBodies[0].rows].map(r=>r.cells[c].textContent.trim());let c=0;
for(let k=0;k<h.length;k++)if(new Set(v(k)).size>new Set(v(c)).size)c=k;
const s=[v(c)];h[c].click();s.push(v(c));h[c].click();s.push(v(c));d.sort=JSON.stringify(s)}
setTimeout(()=>{d.errors=JSON.stringify(__e);d.done='1'},0)});</script>"""


def _chromium(args, tmp_path):
    if CHROMIUM is None:
        pytest.skip("chromium not installed (Debian package 'chromium'); cannot check how "
                    "the HTML reports render")
    cmd = [CHROMIUM, "--headless", "--no-sandbox", "--disable-gpu",
           "--disable-background-networking", "--disable-component-update", "--disable-sync",
           "--no-first-run", f"--user-data-dir={tmp_path / 'chromium-profile'}", *args]
    return subprocess.run(cmd, capture_output=True, timeout=120, check=False)


def browse(page: Path, tmp_path: Path) -> tuple[dict, str]:
    """Open ``page`` 1280 px wide; return what the probe wrote on <body>, and the DOM."""
    text = page.read_text(encoding="utf-8")
    probe = page.with_name(page.stem + ".probe.html")
    probe.write_text(text.replace('<meta charset="utf-8">', '<meta charset="utf-8">' + _HEAD, 1)
                     .replace("</body>", _END + "</body>"), encoding="utf-8")
    r = _chromium(["--window-size=1280,900", "--virtual-time-budget=15000", "--dump-dom",
                   probe.as_uri()], tmp_path)
    dom = r.stdout.decode("utf-8", "replace")
    body = re.search(r"<body([^>]*)>", dom)
    assert body, r.stderr.decode()[-800:]
    found = {k: html.unescape(v) for k, v in re.findall(r'data-(\w+)="([^"]*)"', body.group(1))}
    assert found.get("done") == "1", r.stderr.decode()[-800:]
    return found, dom


def _key(s):
    try:
        return (0, float(s.replace(",", "").split()[0].rstrip("%*")), "")
    except (ValueError, IndexError):
        return (1, 0.0, s)


def _nlf(scale=1.0, channels=("R", "G", "B")):
    x = bin_centers()
    sigma = np.stack([scale * (0.004 + 0.01 * (i + 1) * np.sqrt(x)) for i in range(len(channels))])
    valid = np.zeros((len(channels), N_BINS), bool)
    valid[:, 20:220] = True
    return NLF(x, sigma, valid, channels=channels, method="liu2006")


def _posterior(nlf):
    return PosteriorNLF(nlf.intensity, nlf.sigma, 0.85 * nlf.sigma, 1.2 * nlf.sigma, 0.9, nlf,
                        channels=nlf.channels)


def _stack(nlf):
    s = np.where(nlf.valid, nlf.sigma, np.nan)
    return StackNLF(nlf.intensity, s, 0.97 * s, 1.03 * s, np.where(nlf.valid, 5000, 0),
                    nlf.valid, channels=nlf.channels, n_frames=16,
                    meta={"bit_depth": 12})


def _emva():
    K, sd, eta = 0.3, 10.0, 0.5
    photons = np.geomspace(10, 30000, 20)
    mu_e = eta * photons
    return SimpleNamespace(
        K=K, K_stderr=0.001, mean=K * mu_e + 40, var=K**2 * (sd**2 + mu_e),
        dark_mean=np.full(20, 40.0), dark_var=np.full(20, (K * sd) ** 2), fit_range=(0, 15),
        u_y_sat=float(K * mu_e[17]), photons=photons, quantum_efficiency=eta, sigma_d=sd,
        u_p_sat=float(photons[17]), u_e_sat=float(mu_e[17]), sigma_y_dark=K * sd, bits=12,
        dsnu_dn=0.2, prnu_percent=0.4)


@pytest.fixture(scope="module")
def estimated(tmp_path_factory):
    """``camnoise estimate`` of ten photos-to-be of different noise (one with a CJK name)."""
    d = tmp_path_factory.mktemp("ten")
    rng = np.random.default_rng(20261224)
    paths = []
    for i in range(N_IMAGES):
        clean = make_scene((360, 480), rng=i)
        noisy = np.clip(clean + (0.004 + 0.002 * i) * rng.standard_normal(clean.shape), 0, 1)
        p = d / ("相机_照片.png" if i == 3 else f"photo{i:02d}.png")
        p.write_bytes(report.encode_png(noisy))
        paths.append(p)
    out = d / "out"
    assert cli.main(["estimate", *map(str, paths), "--out", str(out), "-q"]) == 0
    return paths, out


@pytest.fixture(scope="module")
def pages(estimated, tmp_path_factory):
    """One page of every kind: path, the number of images with a sentence."""
    _paths, out = estimated
    d = tmp_path_factory.mktemp("pages")
    post, base = _posterior(_nlf()), _nlf()
    st = _stack(_nlf(1.05))
    jitter = np.random.default_rng(3)  # 2 % per bin: shots of one camera; shot3 is off
    scales = (1.0, 1.01, 0.99, 1.6, 1.02, 1.0, 0.98, 1.01)
    rep = repeatability([dataclass_replace(n, sigma=n.sigma * (1 + 0.02 * jitter.standard_normal(
        n.sigma.shape))) for n in map(_nlf, scales)], labels=[f"shot{i}.jpg" for i in range(8)])
    assert rep.outliers == (3,)
    kinds = {
        "posterior": [report.result_section(post, "p", name="one.png", full_scale=255,
                                            thumb=report.thumbnail(make_scene((200, 300))))],
        "stack": [report.result_section(st, "s", name="session", full_scale=4095),
                  report.emva_section(_emva()),
                  report.profile_section([("DNG NoiseProfile", "s.dng_noiseprofile.json", {
                      "profiles": [{"iso": 100, "values": [1e-4, 1e-6], "fits": [{
                          "plane": "G", "slope": 1e-4, "slope_se": 1e-7, "offset": 1e-6,
                          "offset_se": 1e-9, "n_bins": 20, "rel_residual_rms": 0.01}]}]})])],
        "compare": [report.result_section(compare(post, st), "c", name="one.png vs session",
                                          full_scale=255)],
        "repeatability": [report.result_section(rep, "r", name="eight shots")],
        "batch": report.batch_sections(
            [{"label": f"iso={i}", "page": f"group-{i:03d}.html", "shots": 3 + i,
              "verdict": "consistent", "flagged": i % 2} for i in range(4)],
            [("bad.png", "cannot read bad.png: not a readable image")]),
    }
    kinds["plain estimate"] = [report.result_section(base, "b", name="two.png")]  # no band
    built = {}
    for k, secs in kinds.items():
        report.render_html(f"camnoise: {k}", secs, path=d / f"{k}.html")
        built[k] = (d / f"{k}.html", int(k in ("posterior", "stack", "plain estimate")))
    built["estimate of ten images"] = (next(out.glob("*.report.html")), N_IMAGES)
    rep_html = d / "from-json.html"
    assert cli.main(["report", *map(str, sorted(out.glob("*.nlf.json"))[:3]), "-o",
                     str(rep_html), "-q"]) == 0
    built["camnoise report"] = (rep_html, 3)
    return built


@pytest.mark.parametrize("kind", ["estimate of ten images", "plain estimate", "posterior",
                                  "stack", "compare", "repeatability", "batch",
                                  "camnoise report"])
def test_every_report_kind_renders_in_chromium(kind, pages, tmp_path):
    page, n_images = pages[kind]
    found, dom = browse(page, tmp_path)
    assert int(found["scroll"]) <= 1280, f"{kind}: scrolls sideways ({found['scroll']} px)"
    assert int(found["images"]) == int(found["loaded"]), f"{kind}: an image did not load"
    assert json.loads(found["errors"]) == [], f"{kind}: console errors"
    # the sentence first, per image (each image's section starts with it), on every page
    assert len(re.findall(r'<h2>[^<]*</h2>\s*<p class="summary">Noise σ ≈', dom)) == n_images
    assert re.search(r'<h2>[^<]*</h2>\s*<p class="summary">\w', dom)
    if kind == "repeatability":  # the outlier is named in the sentence
        assert "1 of 8 shots disagree with the others: shot3.jpg" in dom
    before, up, down = json.loads(found["sort"])
    assert sorted(before, key=_key) == up, f"{kind}: the first click sorts up"
    assert [_key(v) for v in down] == sorted(map(_key, before), reverse=True)
    assert up != before or down != before, f"{kind}: a click reorders no row"


def test_the_probe_sees_a_blocked_fetch_and_a_broken_image(pages, tmp_path):
    """The checks above can fail: an external image is blocked (the page fetches nothing)."""
    page = tmp_path / "bad.html"
    text = pages["plain estimate"][0].read_text()
    page.write_text(text.replace("</h1>", '</h1><img src="https://example.com/x.png">', 1))
    found, _ = browse(page, tmp_path)
    assert any("blocked" in e for e in json.loads(found["errors"]))
    assert int(found["loaded"]) < int(found["images"])


def test_ten_images_make_at_most_3_mb_and_name_no_url(estimated):
    _paths, out = estimated
    page = next(out.glob("*.report.html"))
    text = page.read_text(encoding="utf-8")
    assert page.stat().st_size <= 3_000_000
    assert text.count('<p class="summary">Noise σ ≈') == N_IMAGES
    assert text.count("data:image/jpeg;base64,") == N_IMAGES  # one thumbnail per image
    bare = re.sub(r"data:image/(png|jpeg);base64,[A-Za-z0-9+/=]+", "", text)
    assert "://" not in bare
    assert "相机_照片.png" in text
    # the summary table links to every image's section
    anchors = re.findall(r'<a href="#([^"]+)">', text)
    assert len(anchors) == N_IMAGES
    assert all(f'id="{a}"' in text for a in anchors)


def test_warnings_every_image_shares_are_said_once(tmp_path):
    low = {"channels": ["Y"], "score": [0.1], "labels": ["low"], "label": "low",
           "measures": {"excess": [2.0]}, "reasons": [["blocks lie 2.00x above the curve "
                                                       "(texture, not noise)"]]}
    secs = [report.result_section(dataclass_replace(_nlf(channels=("Y",)), confidence=low),
                                  f"{i}.png", anchor=f"i{i}",
                                  warnings=["MAP solver did not converge"] if i == 0 else ())
            for i in range(3)]
    page = report.overview(secs)
    assert [a.where for a in page[0].advice] == ["All 3 images"]
    assert page[0].advice[0].seen == "texture may be read as noise"
    assert "raw file" in page[0].advice[0].action
    assert [len(s.advice) for s in page[1:]] == [1, 0, 0]  # only the one image's own warning
    assert page[1].advice[0].means.startswith("the curve is the best point found")


def test_the_thumbnail_outlines_the_blocks_that_set_the_envelope():
    from camnoise.nlf import NoiseSamples

    s = NoiseSamples(np.array([0.5, 0.5, 0.51, 0.9]), np.array([0.02, 0.01, 0.05, 0.03]),
                     np.full(4, 256.0), np.array([0, 0, 0, 0]), np.full(4, 200.0),
                     block=np.array([[0, 0, 16], [32, 48, 16], [64, 0, 32], [96, 96, 16]]))
    np.testing.assert_array_equal(report.envelope_blocks(s), [[32, 48, 16], [96, 96, 16]])


def dataclass_replace(obj, **kw):
    import dataclasses

    return dataclasses.replace(obj, **kw)


def test_the_readme_shows_a_screenshot_of_a_real_report():
    repo = Path(__file__).resolve().parents[2]
    readme = (repo / "README.md").read_text(encoding="utf-8")
    assert "](docs/report-screenshot.png)" in readme
    png = (repo / "docs" / "report-screenshot.png").read_bytes()
    assert png[:8] == b"\x89PNG\r\n\x1a\n"
    assert int.from_bytes(png[16:20], "big") == 1280  # the page at 1280 px
    assert "docs\" / \"report-screenshot.png" in (repo / "tools" / "make_report_screenshot.py"
                                                  ).read_text(encoding="utf-8")


def test_a_report_from_saved_json_finds_its_photos_and_their_patches(pages):
    text = pages["camnoise report"][0].read_text(encoding="utf-8")
    assert text.count("data:image/jpeg;base64,") == 3  # the inputs are still there
    assert len(re.findall(r"read from the \d+ flattest of [\d,]+ patches", text)) == 3


def test_advice_follows_what_the_warning_says():
    off = ("low confidence in channels R, G: even the least textured blocks are 0.89 "
           "correlated across channels; the curve may be off by 20 % or more")
    tex = "low confidence in channel Y: blocks lie 3.1x above the curve; the image may show " \
          "texture rather than noise"
    from camnoise.outputs.pages import advice_for

    (a,), (b,) = advice_for([off]), advice_for([tex])
    assert a.means.startswith("σ may be off by 20 %")
    assert "--uncertainty" in a.action
    assert b.means.startswith("σ may read high")
    assert "flatter scene" in b.action
    assert advice_for(["something else"])[0].means == ""  # shown as it is


def test_image_section_says_when_the_noise_looks_processed():
    # the estimate's plain note on in-camera processing reaches the page's text
    import numpy as np

    from camnoise.nlf import NLF, bin_centers
    from camnoise.outputs.pages import result_section

    x = bin_centers()
    note = "the noise is correlated over 10 px² (processed in camera: JPEG or denoising)"
    nlf = NLF(x, np.full((1, x.size), 0.01), np.ones((1, x.size), bool), channels=("Y",),
              confidence={"channels": ["Y"], "score": [1.0], "labels": ["high"],
                          "label": "high", "measures": {}, "reasons": [[]], "notes": [note]})
    assert note in result_section(nlf, "a.png", figures=False).text
